#!/usr/bin/env bash
# The device-side steps of GPU.md's recipe, run from the project root on the GPU machine:
#   bash benchmarks/gpu_run.sh install min mpc full      (then: bash benchmarks/gpu_run.sh ncu)
# install: joins the Warp wheel's parts (.whl/p0..p2, copied to $HOME/w) and installs them with
# the project wheel (.whl/proj) into $HOME/site. Results go to $OUT (the device tool's folder).
export PYTHONUNBUFFERED=1 PYTHONPATH=$HOME/site
B=${BENCH:-benchmarks}
OUT=${OUT:-/tmp/gpu_out}
for step in "$@"; do
  echo "=== $step $(date -u +%T)"
  case $step in
    install)
      mkdir -p "$HOME/w" && cp .whl/p2/* "$HOME/w/" || exit 1
      for part in "$HOME"/w/*.whl.part.00; do
        whl=${part%.part.00}; cat "$whl".part.* > "$whl" && rm -f "$whl".part.* || exit 1
      done
      python3 -m pip install -q --no-index --no-deps --target "$HOME/site" "$HOME"/w/*.whl .whl/proj/*.whl || exit 1
      python3 -c "import warp, newton, physflow; print('warp', warp.__version__, 'newton', newton.__version__)" || exit 1
      nvidia-smi --query-gpu=name,driver_version,clocks.sm,clocks.max.sm,temperature.gpu,power.draw --format=csv ;;
    min) timeout 220 python3 "$B/gpu_tiled.py" --device cuda:0 --out "$OUT/min" --minimal ;;
    mpc) timeout 120 python3 "$B/mpc_rope.py" --device cuda:0 --seeds 2 --json "$OUT/mpc_straighten_cuda0.json" ;;
    full) timeout "${FULL_S:-300}" python3 "$B/gpu_tiled.py" --device cuda:0 --out "$OUT/full" ;;
    ncu) timeout 150 ncu --clock-control none --section SpeedOfLight --section Occupancy --section WarpStateStats \
           -k regex:simulate_frame_tiled -c 1 python3 "$B/gpu_tiled.py" --device cuda:0 --out /tmp/p \
           --profile "${NCU_ROPES:-1024}" ;;
    *) echo "unknown step $step"; exit 2 ;;
  esac
  echo "=== $step rc=$? $(date -u +%T)"
done
