#!/usr/bin/env bash
# Run one case serially and under `mpirun -np 2`, then compare the two DEM tensors.
#
#   bash examples/mpirun/run_two_ranks.sh [CASE.toml] [PARTICLES]
#
# Defaults: examples/oil_shale/case.toml at 4000 disks. Uses the venv of the README (.venv, or
# $VENV). The two-rank run reuses the packing the serial run generated (the packing cache is keyed
# by the packing parameters, not the rank count), so the tensors differ only by the relaxation's
# convergence tolerance: each relaxation stops with an estimated remaining stress change below
# tol (3e-4), so the two answers differ by less than 2 tol; the script fails if they do not.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/../.." && pwd)
bin=${VENV:-$root/.venv}/bin
case=${1:-$root/examples/oil_shale/case.toml}
particles=${2:-4000}
out=${OUT:-mpirun_results}
mkdir -p "$out"

echo "== serial run ($particles disks)"
"$bin/rve-toolkit" run "$case" --particles "$particles" --out "$out/serial" --overwrite --json > "$out/serial.json"
echo "== the same case on 2 MPI ranks"
"$bin/mpirun" -np 2 "$bin/rve-toolkit" run "$case" --particles "$particles" --out "$out/two_ranks" \
    --overwrite --json > "$out/two_ranks.json"

"$bin/python" - "$out/serial.json" "$out/two_ranks.json" <<'PY'
import json, sys
import numpy as np
one, two = (json.load(open(p)) for p in sys.argv[1:3])
C1, C2 = np.array(one["dem"]["C"]), np.array(two["dem"]["C"])
diff = float(np.abs(C1 - C2).max() / np.abs(C1).max())
print(f"max |C(1 rank) - C(2 ranks)| / max |C| = {diff:.2e}")
for name, d in (("1 rank", one), ("2 ranks", two)):
    t = d["timing"]
    print(f"{name:8s} loading {t['loading']:6.1f} s, total {t['total']:6.1f} s, steps {d['dem']['steps']}")
tol = 3e-4  # LoadProtocol().tol: relative stress error of each relaxation
sys.exit(0 if diff < 2 * tol else f"tensors differ by {diff:.2e} > 2 x the tolerance {tol}")
PY
