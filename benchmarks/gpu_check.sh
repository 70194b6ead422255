#!/usr/bin/env bash
# Everything the README's GPU numbers need, in one run, written to benchmarks/measured/<device>/:
#   doctor.txt          `python -m cbev doctor` (device, driver, CUDA build, kernel compiler, weights cache)
#   runtime.md / *.csv  benchmarks/bench_runtime.py at the paper's sizes: F_A, F_B, matching per candidate at
#                       n_theta 1 and 32, one training step of each stage (bf16 autocast on CUDA), retrieval
#   dag.txt, rules/     the synthetic default DAG (`snakemake tables`) on this device, from a scratch copy of
#                       the working tree: its wall time, Snakemake's per-job benchmark files, tables/claims.md
#
# Usage: benchmarks/gpu_check.sh [--quick] [--dag full|dry|none] [--jobs N] [--out DIR]
#   --quick   reduced sizes and the smoke DAG, on whatever device there is (what the tests run on the CPU)
#   --dag     full: run the DAG (default); dry: only `snakemake -n` (tests); none: skip it
set -euo pipefail
cd "$(dirname "$0")/.."
repo=$(pwd)

quick="" dag="full" jobs=4 out=""
while [[ $# -gt 0 ]]; do
    case "$1" in
        --quick) quick="--quick"; shift ;;
        --dag) dag="$2"; shift 2 ;;
        --jobs) jobs="$2"; shift 2 ;;
        --out) out="$2"; shift 2 ;;
        -h|--help) sed -n '2,13p' "$0"; exit 0 ;;
        *) echo "gpu_check.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
    esac
done
case "$dag" in full|dry|none) ;; *) echo "gpu_check.sh: --dag must be full, dry or none, not '$dag'" >&2; exit 2 ;; esac

# The device this run measures, and a folder name for it ("nvidia-h100-80gb-hbm3", or "cpu").
read -r device slug < <(python - <<'EOF'
import re, torch
if torch.cuda.is_available():
    print("cuda", re.sub(r"[^a-z0-9]+", "-", torch.cuda.get_device_name(0).lower()).strip("-"))
else:
    print("cpu", "cpu")
EOF
)
out=${out:-benchmarks/measured/$slug}
mkdir -p "$out"
out=$(cd "$out" && pwd)
echo "gpu_check: device $device, writing to $out" >&2
if [[ "$device" == "cpu" && -z "$quick" ]]; then
    echo "gpu_check: no usable GPU; measuring on the CPU at the paper's sizes takes hours (use --quick)" >&2
fi

# 1. Can this machine run the suite? (a problem is recorded, not fatal: the benchmarks still tell)
python -m cbev doctor > "$out/doctor.txt" 2>&1 || echo "gpu_check: doctor reported a problem, see $out/doctor.txt" >&2

# 2. Runtime at the paper's sizes (reduced with --quick).
python benchmarks/bench_runtime.py --device "$device" $quick --out-dir "$out" --markdown "$out/runtime.md" \
    --rule-benchmarks "$out/rules" > /dev/null 2> "$out/bench_runtime.log"

# 3. The synthetic default DAG on this device, in a scratch copy so that earlier results cannot make it a no-op.
if [[ "$dag" != "none" ]]; then
    scratch=$(mktemp -d)
    trap 'rm -rf "$scratch"' EXIT
    # the repository's own files: git's list where there is one, else the tree without run outputs
    if git -C "$repo" rev-parse --git-dir > /dev/null 2>&1; then
        git -C "$repo" ls-files -co --exclude-standard -z | tar -C "$repo" --null -T - -cf - | tar -C "$scratch" -xf -
    else
        tar -C "$repo" --exclude=./.venv --exclude=./.snakemake --exclude=./data --exclude=./logs \
            --exclude=./figures --exclude='./results/*/*' --exclude=./benchmarks/measured -cf - . \
            | tar -C "$scratch" -xf -
        find "$scratch/results" "$scratch/tables" -mindepth 1 -maxdepth 1 ! -name README.md ! -name published.csv \
            -exec rm -rf {} +
    fi
    profile=()
    [[ -n "$quick" ]] && profile=(--workflow-profile workflow/profiles/ci)
    dry=()
    [[ "$dag" == "dry" ]] && dry=(-n)
    start=$(date +%s)
    (cd "$scratch" && snakemake tables "${profile[@]}" "${dry[@]}" -j "$jobs" --resources gpu=1 \
        --config device="$device") > "$out/dag.log" 2>&1
    wall=$(( $(date +%s) - start ))
    {
        echo "snakemake tables ${profile[*]} ${dry[*]} -j $jobs --resources gpu=1 --config device=$device"
        echo "wall_s: $wall"
    } > "$out/dag.txt"
    if [[ "$dag" == "full" ]]; then
        mkdir -p "$out/rules"
        cp "$scratch"/results/benchmarks/*.tsv "$out/rules/"
        cp "$scratch/tables/claims.md" "$out/claims.md"
        # re-render with the DAG's per-rule times, measuring nothing again
        python benchmarks/bench_runtime.py --from-csv "$out" --rule-benchmarks "$out/rules" \
            --markdown "$out/runtime.md" > /dev/null
    fi
    echo "gpu_check: DAG ($dag) took $wall s" >&2
fi
echo "gpu_check: done; commit $out and quote its runtime.md in the README" >&2
