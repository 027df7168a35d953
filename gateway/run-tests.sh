#!/usr/bin/env bash
# sim-gateway's tests: installs iptables when it is missing (Debian's package; as root, as CI
# runs: the tests on simulated machines cut and thin the link with it), then builds and tests
# the workspace. The tests run the main workspace's debug binaries, and the Python package's
# environment (`target/python-venv`), which README's test command makes first.
set -euo pipefail
cd "$(dirname "$0")"
if [ "$(id -u)" = 0 ] && ! command -v iptables >/dev/null 2>&1; then
    echo "installing iptables" >&2
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq iptables >/dev/null
fi
t0=$SECONDS
cargo build --locked
echo "<== gateway build: $((SECONDS - t0)) s" >&2
t0=$SECONDS
SPHERETRACK_PYTHON=../target/python-venv/bin/python cargo test --locked
echo "<== gateway test: $((SECONDS - t0)) s" >&2
