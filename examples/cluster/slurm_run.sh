#!/bin/bash
# Run one case across cluster nodes with SLURM (submit from the repository root):
#
#   sbatch examples/cluster/slurm_run.sh                                     # oil shale, 1M disks
#   CASE=my/case.toml PARTICLES=250000 sbatch --nodes=1 examples/cluster/slurm_run.sh
#
# Every rank runs the same driver (`rve-toolkit run`); LAMMPS splits the disks between the ranks;
# only rank 0 prints and writes. The run folder is a checkpoint: if the job is killed (time limit,
# node failure, preemption) or requeued, the next start continues from the last completed stage
# (packing, calibration, each load case) with `--resume`.
#SBATCH --job-name=rve-toolkit
#SBATCH --nodes=2
#SBATCH --ntasks-per-node=32
#SBATCH --cpus-per-task=1
#SBATCH --time=04:00:00
#SBATCH --requeue
#SBATCH --output=rve-toolkit-%j.out
set -euo pipefail

cd "${SLURM_SUBMIT_DIR:-.}"
VENV=${VENV:-$PWD/.venv}                  # made by the README's install command, on a shared disk
CASE=${CASE:-examples/oil_shale/case.toml}
PARTICLES=${PARTICLES:-1000000}
RUN_DIR=${RUN_DIR:-rve-run-$(basename "${CASE%.toml}")-$PARTICLES}
export RVE_TOOLKIT_CACHE=${RVE_TOOLKIT_CACHE:-$PWD/.rve-cache}   # packings, calibration tables: shared
export OMP_NUM_THREADS=1

# The mpich wheel's mpirun (Hydra) starts the ranks through SLURM on the job's nodes. A site MPI
# that is ABI compatible with MPICH (MPICH, Intel MPI, Cray MPICH) can replace it: put its libmpi
# first on LD_LIBRARY_PATH and launch with `srun` instead.
launch=("$VENV/bin/mpirun" -launcher slurm -np "${SLURM_NTASKS:-2}")

if [ -f "$RUN_DIR/results.h5" ] && [ ! -f "$RUN_DIR/results.json" ]; then
    echo "continuing the interrupted run in $RUN_DIR"
    "${launch[@]}" "$VENV/bin/rve-toolkit" run "$CASE" --resume "$RUN_DIR"
elif [ ! -f "$RUN_DIR/results.json" ]; then
    "${launch[@]}" "$VENV/bin/rve-toolkit" run "$CASE" --particles "$PARTICLES" --out "$RUN_DIR"
else
    echo "$RUN_DIR/results.json exists: nothing to do"
fi
