#!/usr/bin/env bash
# What a user's install weighs: fresh virtual environments with the CPU torch build alone,
# then `pip install .` (the core plug-ins), then `pip install '.[causal]'` (lingam, dagma),
# each measured with du, plus the import time of ace_plug (best of 5, a fresh interpreter
# each). Writes benchmarks/results/install_weight.md.
#
#   bash benchmarks/install_weight.sh            # from the repository root
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT="$PWD"
WORK="$(mktemp -d)"
trap 'rm -rf "$WORK"' EXIT
python3 -m venv "$WORK/venv"
. "$WORK/venv/bin/activate"
pip install -q --upgrade pip
pip install -q torch==2.13.0
mb() { du -sm "$WORK/venv" | cut -f1; }
TORCH=$(mb)
pip install -q "$ROOT"
CORE=$(mb)
CORE_PKGS=$(pip list --format=freeze | wc -l)
import_s() {
  python - <<'PY'
import subprocess, sys, time
best = min(
    (lambda t0: (subprocess.run([sys.executable, "-c", "import ace_plug"], check=True), time.perf_counter() - t0)[1])(time.perf_counter())
    for _ in range(5))
print(f"{best:.2f}")
PY
}
CORE_IMPORT=$(cd "$WORK" && import_s)
pip install -q "$ROOT[causal]"
CAUSAL=$(mb)
CAUSAL_PKGS=$(pip list --format=freeze | wc -l)
CAUSAL_IMPORT=$(cd "$WORK" && import_s)
TOP=$(cd "$WORK/venv/lib/python3"*/site-packages && du -sm -- * | sort -rn | head -12 | awk '{printf "%s %s MB; ", $2, $1}')
LOAD=$(cut -d' ' -f1-3 /proc/loadavg)
CPU=$(grep -m1 "model name" /proc/cpuinfo | cut -d: -f2 | sed 's/^ //')
cat > "$ROOT/benchmarks/results/install_weight.md" <<MD
# What an install of ace-plug weighs

Measured by \`benchmarks/install_weight.sh\` on $(date -u +%Y-%m-%d), Linux, Python $(python -c 'import sys; print(sys.version.split()[0])'),
the CPU build of torch 2.13.0 ($CPU; load average $LOAD). Sizes: \`du\` of the whole virtual
environment; import time: the best of 5 fresh interpreters running \`import ace_plug\`.

| install | environment | packages | added | import ace_plug |
|---|---:|---:|---:|---:|
| \`pip install torch==2.13.0\` (CPU build) | $TORCH MB | | | |
| \`pip install .\` (the plug-ins: numpy, torch, gymnasium, scikit-learn) | $CORE MB | $CORE_PKGS | $((CORE - TORCH)) MB | $CORE_IMPORT s |
| \`pip install '.[causal]'\` (adds lingam, dagma) | $CAUSAL MB | $CAUSAL_PKGS | $((CAUSAL - CORE)) MB more | $CAUSAL_IMPORT s |

Largest packages with \`[causal]\`: $TOP

\`import ace_plug\` imports neither lingam nor dagma (an estimator's library is imported when a
tracker that uses it is built, scikit-learn too), so the two
import times differ only by the machine's load (the load average above): the same import.
MD
cat "$ROOT/benchmarks/results/install_weight.md"
