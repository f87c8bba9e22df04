#!/usr/bin/env bash
# Sort-last rendering over 1, 2, 4 and 8 MPI ranks on a 512^3 volume read from a file: per rank
# its peak resident memory, read time, render time, compositing time and bytes sent, from the
# `distributed` part of --stats (docs/distributed.md has the method and the figures).
#
#   bash scripts/mpi_scaling.sh [RANKS ...]     (default: 1 2 4 8)
#
# Needs Open MPI (apt-get install openmpi-bin libopenmpi-dev libclang-dev). Builds the binary
# with the mpi feature, writes the shell scene (512^3 u8, 134 MB) once into the data cache
# (~/.cache/sampar-data, or $SAMPAR_DATA), and renders its default 512x512 perspective frame
# as a 4-frame --repeat with one thread per rank (--oversubscribe: more ranks than cores).
set -euo pipefail
cd "$(dirname "$0")/.."
ranks=("$@")
[ ${#ranks[@]} -gt 0 ] || ranks=(1 2 4 8)
data=${SAMPAR_DATA:-$HOME/.cache/sampar-data}
mkdir -p "$data"
volume="$data/shell-512.nrrd"
cargo build --release -q --features mpi --bin sampar --example write_scene
[ -f "$volume" ] || target/release/examples/write_scene shell 512 "$volume"
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
root=()
[ "$(id -u)" = 0 ] && root=(--allow-run-as-root)
printf '%5s %10s %12s %12s %12s %12s %12s %12s\n' ranks frame_ms "peak_MB(max)" \
  "read_s(max)" "render_ms" "composite_ms" "sent_MB" "read_MB"
for n in "${ranks[@]}"; do
  mpirun "${root[@]}" --oversubscribe -n "$n" target/release/sampar render "$volume" \
    --size 512,512 --threads 1 --repeat 4 -q -o "$out/frame.exr" --stats "$out/stats.json"
  python3 - "$out/stats.json" "$n" <<'PY'
import json, statistics, sys
s = json.load(open(sys.argv[1]))
n = int(sys.argv[2])
frames = s["frame_render_seconds"][1:] or s["frame_render_seconds"]
d = s.get("distributed")
ranks = d["per_rank"] if d else [{
    "peak_resident_bytes": s["memory"]["peak_resident_bytes"], "read_seconds": s["timings"]["load_seconds"],
    "render_seconds": s["timings"]["render_seconds"], "composite_seconds": 0, "bytes_sent": 0,
    "bytes_read": s["dims"][0] * s["dims"][1] * s["dims"][2]}]
count = len(s["frame_render_seconds"])
peak = max(r["peak_resident_bytes"] or 0 for r in ranks) / 1e6
read = max(r["read_seconds"] for r in ranks)
render = statistics.mean(r["render_seconds"] for r in ranks) / count * 1e3
comp = statistics.mean(r["composite_seconds"] for r in ranks) / count * 1e3
sent = sum(r["bytes_sent"] for r in ranks) / count / 1e6
read_mb = max(r["bytes_read"] for r in ranks) / 1e6
print(f"{n:5d} {statistics.median(frames)*1e3:10.1f} {peak:12.1f} {read:12.2f} {render:12.1f} {comp:12.1f} {sent:12.2f} {read_mb:12.1f}")
PY
done
