#!/usr/bin/env bash
# Servo timing against cyclictest, side by side in one run.
#
#   benches/rt-latency.sh [SECONDS]
#
# Runs the whole system (`ar3n up`, ER on the Lissajous shape, repeated) for SECONDS (60 by
# default) while cyclictest runs at the same priority (FIFO 80) and interval (1 ms) on both
# CPUs, then prints both distributions. cyclictest's figures are the floor a user-space
# 1 kHz loop can reach on this kernel at this moment. Needs Debian's rt-tests; run as root
# for SCHED_FIFO (otherwise both run at normal priority and the script says so).
set -euo pipefail
secs=${1:-60}
cd "$(dirname "$0")/.."
command -v cyclictest >/dev/null || { echo "cyclictest not found: apt-get install rt-tests" >&2; exit 1; }
cargo build --release --workspace --bins -q
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
inst="bench-$$"
printf '[[trial]]\nname = "bench"\nshapes = "lissajous"\nrepetitions = 20\nassistance = "er"\n' > "$work/session.toml"

echo "machine: $(nproc) CPUs, $(uname -sr), $(uname -v | grep -q PREEMPT_RT && echo PREEMPT_RT || echo 'not PREEMPT_RT'), load $(cut -d' ' -f1-3 /proc/loadavg), $(systemd-detect-virt 2>/dev/null || echo unknown virt)"
echo "running ${secs} s ..."
cyclictest --mlockall --smp --priority=80 --interval=1000 --distance=0 --duration="${secs}" \
  --histogram=20000 --quiet > "$work/cyclictest.txt" 2>&1 &
ct=$!
./target/release/ar3n up --headless --instance "$inst" --session "$work/session.toml" \
  --duration "${secs}s" > "$work/up.txt" 2> "$work/up.log" || true
wait "$ct" || true

run_dir="${AR3N_RUN_DIR:-/tmp/ar3n}/$inst"
# cyclictest histogram: one row per µs bin, one column per CPU; overflows count as the max.
awk -v OFS='\t' '
  /^[0-9]/ { for (c = 2; c <= NF; c++) { n[c-1] += $c; h[c-1, $1 + 0] = $c }; ncpu = NF - 1 }
  /^# Max Latencies:/ { for (c = 4; c <= NF; c++) mx[c-3] = $c + 0 }
  /^# Histogram Overflows:/ { for (c = 4; c <= NF; c++) ov[c-3] = $c + 0 }
  END {
    for (c = 1; c <= ncpu; c++) {
      tot = n[c] + ov[c]; split("0.5 0.99 0.999", q, " "); acc = 0; k = 1
      for (b = 0; b < 20000 && k <= 3; b++) {
        acc += h[c, b]
        while (k <= 3 && acc >= q[k] * tot) { p[k] = b; k++ }
      }
      while (k <= 3) { p[k] = mx[c]; k++ }
      printf "cyclictest cpu%d\t%d\t%d\t%d\t%d\t%d\n", c - 1, p[1], p[2], p[3], mx[c], tot
    }
  }' "$work/cyclictest.txt" > "$work/ct.tsv"

python_free_json() { # file key.subkey -> value (no jq or python needed)
  tr -d '\n ' < "$1" | sed -E "s/.*\"$2\":\{([^}]*)\}.*/\1/" | tr ',' '\n' | sed -E 's/"([a-z0-9]+)":/\1 /'
}
row() { # label file key
  local f="$2"; [ -f "$f" ] || { echo -e "$1\t-"; return; }
  local v; v=$(python_free_json "$f" "$3")
  local g; g() { echo "$v" | awk -v k="$1" '$1 == k { printf "%d", $2 / 1000 }'; }
  echo -e "$1\t$(g p50)\t$(g p99)\t$(g p999)\t$(g max)\t$(echo "$v" | awk '$1 == "count" { print $2 }')"
}
{
  echo -e "loop (µs)\tp50\tp99\tp99.9\tmax\tsamples"
  cat "$work/ct.tsv"
  row "device wake latency" "$run_dir/device-stats.json" wake_latency
  row "device period jitter" "$run_dir/device-stats.json" period_jitter
  row "servo wake (state→wake)" "$run_dir/servo-stats.json" wake_latency
  row "servo period jitter" "$run_dir/servo-stats.json" period_jitter
  row "servo compute" "$run_dir/servo-stats.json" compute
  row "state-to-command" "$run_dir/servo-stats.json" latency
} | column -t -s $'\t'
grep -E "cycles|state-to-command" "$work/up.txt" | sed 's/^/  /'
grep -E "fifo|realtime" "$work/up.log" | sed -E 's/^[^ ]+ +//' | head -3
