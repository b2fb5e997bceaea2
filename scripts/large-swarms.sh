#!/usr/bin/env bash
# Large swarms with the default configuration: the four scenarios at each swarm size (default
# 10^5 and 10^6 agents; random start, M = 256, as issue 25 measured them), release build,
# headless. Prints one line per trial: final E, the stability watch's verdict, the longest step,
# wall time and the load average at its start. The recordings go to a temporary directory that
# is removed at the end (positions only at the first and last tick, no plots: a 10^6-agent
# trial would otherwise write gigabytes).
#
#   scripts/large-swarms.sh            # 100000 and 1000000 agents
#   scripts/large-swarms.sh 10000      # the sizes given
set -euo pipefail
cd "$(dirname "$0")/.."

sizes=("$@")
[ ${#sizes[@]} -gt 0 ] || sizes=(100000 1000000)

cargo build --release --quiet --bin swarmlab
bin=target/release/swarmlab
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

for n in "${sizes[@]}"; do
    for name in monomodal-regulation multimodal-regulation monomodal-tracking multimodal-tracking; do
        load=$(cut -d' ' -f1-3 /proc/loadavg)
        out="$work/$name-$n"
        "$bin" trial run "config/scenarios/$name.toml" --out "$out" --quiet \
            --set agents.count="$n" --set grid.mesh=256 --set agents.init='"random"' \
            --set output.positions_every=1000000 --set output.plots=false >/dev/null
        python3 - "$out/summary.json" "$n" "$name" "$load" <<'EOF'
import json, sys
s = json.load(open(sys.argv[1]))
print(f"N {sys.argv[2]:>8} {sys.argv[3]:<22} final E {s['final_ebar_pct']:6.2f} %  "
      f"{s['reason']:<9} max step {s['max_step']:.3f} (limit {s['step_limit']:.3f})  "
      f"{s['ticks']} ticks in {s['wall_time_s']:.1f} s, tick p50 {s['tick_compute_us']['p50'] / 1e3:.1f} ms  "
      f"load {sys.argv[4]}")
EOF
        rm -rf "$out"
    done
done
