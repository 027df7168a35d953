#!/usr/bin/env bash
# One lockstep latency round for an A/B of two builds: a lockstep sim-server from DIR on a
# prefix of its own, sim-latency from DIR as its only driver (20 000 steps, N = 6), both waiting
# with WAIT (block, spin or hybrid[:US]). Prints sim-latency's percentiles and step rate.
# Usage: peers/lockstep_round_trip.sh DIR WAIT   (DIR holds sim-server and sim-latency)
set -euo pipefail
dir=$1
wait=$2
prefix=ab_$$_
"$dir/sim-server" serve --scenario paper-complete-exact --until 1000000 --pace lockstep \
    --target-control external --wait "$wait" --prefix "$prefix" --instance ab >/dev/null 2>&1 &
server=$!
trap 'kill -INT $server 2>/dev/null; wait $server 2>/dev/null || true' EXIT
"$dir/sim-latency" --wait "$wait" --prefix "$prefix" --instance ab --steps 20000
