#!/usr/bin/env bash
# The latency through two gateways against raw Zenoh over the same link, in one run
# (BENCHMARKS.md, "Across hosts: simulated machines"). As root: two machines as in
# tests/machines.rs (network and mount namespaces, private tmpfs on /dev/shm and /tmp/iceoryx2,
# a veth pair 10.78.0.1 <-> 10.78.0.2), then ROUNDS times, in turn:
#   - `sim-latency` on machine B against a lockstep `sim-server` on A through the two gateways;
#   - `zenoh_ping` (gateway/examples) between the same two machines, raw Zenoh pub/sub;
#   - `sim-latency` on machine A, against the same server without gateways.
# Release builds first:
#   cargo build --release --workspace --bins && (cd gateway && cargo build --release --bins --examples)
#   gateway/bench-veth.sh [STEPS] [ROUNDS] [GATEWAY_WAIT: block, spin or hybrid:US]
# SIM_LATENCY=PATH runs another build of sim-latency (an A/B of the client); SIM_LATENCY_ARGS
# adds to its flags (say `--wait spin`); SIM_GATEWAY=PATH runs another build of the gateways;
# BENCH_KEEP=1 keeps the processes' logs.
set -euo pipefail
cd "$(dirname "$0")/.."
steps=${1:-5000}
rounds=${2:-3}
wait=${3:-block}
bin=$PWD/target/release
gw=$PWD/gateway/target/release
work=$(mktemp -d /tmp/bench-veth.XXXXXX)
pids=()
# Every process in the machines' network namespaces, the holders last: a process started there
# in the background is a subshell's child, which killing the subshell would leave running.
cleanup() {
    local ns
    for m in "${pids[@]}"; do
        ns=$(readlink "/proc/$m/ns/net" 2>/dev/null) || continue
        for p in /proc/[0-9]*; do
            if [ "${p#/proc/}" != "$m" ] && [ "$(readlink "$p/ns/net" 2>/dev/null)" = "$ns" ]; then
                kill -9 "${p#/proc/}" 2>/dev/null || true
            fi
        done
        kill -9 "$m" 2>/dev/null || true
    done
    wait 2>/dev/null || true
    # The processes' logs, kept with BENCH_KEEP=1.
    if [ "${BENCH_KEEP:-0}" = 1 ]; then echo "logs in $work"; else rm -rf "$work"; fi
}
trap cleanup EXIT

machine() { # NAME: starts a holder, prints its pid
    unshare --net --mount --propagation private -- sh -c \
        'mount -t tmpfs -o size=1g tmpfs /dev/shm && mkdir -p /tmp/iceoryx2 && mount -t tmpfs tmpfs /tmp/iceoryx2 && ip link set lo up && exec sleep 100000' \
        >/dev/null 2>&1 &
    echo $!
}
a=$(machine); pids+=("$a")
b=$(machine); pids+=("$b")
sleep 0.3
ip link add bva$$ type veth peer name bvb$$
ip link set bva$$ netns "$a"
ip link set bvb$$ netns "$b"
nsenter -t "$a" -n sh -c "ip addr add 10.78.0.1/24 dev bva$$ && ip link set bva$$ up"
nsenter -t "$b" -n sh -c "ip addr add 10.78.0.2/24 dev bvb$$ && ip link set bvb$$ up"
on() { local m=$1; shift; nsenter -t "$m" -n -m -- "$@"; }

on "$a" $bin/sim-server serve --instance bench --scenario paper-complete-exact --pace lockstep --target-control external --until 1000000 >"$work/server.log" 2>&1 &
on "$a" "${SIM_GATEWAY:-$gw/sim-gateway}" --role server --instance bench --zenoh-config $PWD/gateway/zenoh-listen.json5 --listen tcp/10.78.0.1:7447 --wait "$wait" >"$work/gwa.log" 2>&1 &
on "$b" "${SIM_GATEWAY:-$gw/sim-gateway}" --role client --instance bench --zenoh-config $PWD/gateway/zenoh-connect.json5 --connect tcp/10.78.0.1:7447 --wait "$wait" >"$work/gwb.log" 2>&1 &
on "$a" $gw/examples/zenoh_ping pong --listen tcp/10.78.0.1:7450 >"$work/pong.log" 2>&1 &
sleep 2
echo "gateways --wait $wait; load: $(cut -d' ' -f1-3 /proc/loadavg)"
for r in $(seq "$rounds"); do
    on "$b" "${SIM_LATENCY:-$bin/sim-latency}" --instance bench --steps "$steps" --connect-timeout 30 ${SIM_LATENCY_ARGS:-} 2>&1 | sed "s/^/round $r gateway: /"
    on "$b" $gw/examples/zenoh_ping ping --connect tcp/10.78.0.1:7450 --count "$steps" --size 600 | sed "s/^/round $r /"
    # The same server from its own machine: what two iceoryx2 hand-overs and a step cost here.
    on "$a" "${SIM_LATENCY:-$bin/sim-latency}" --instance bench --steps "$steps" --connect-timeout 30 ${SIM_LATENCY_ARGS:-} 2>&1 | sed "s/^/round $r local: /"
done
echo "load: $(cut -d' ' -f1-3 /proc/loadavg)"
