#!/bin/sh
# The jax-md peer of benchmarks/packing_benchmark.py, in its own virtual environment (default
# ./benchvenv; give another path as $1). `pip install jax-md` does not finish here: pip's resolver
# backtracks through jax-md's dependency tree for more than 25 minutes (seen 2026-12-22), so jax is
# pinned first and jax-md and its pure-Python dependencies go in without resolution. Checked on a
# fresh machine (Python 3.11): `import jax_md` works and the benchmark's peer rows converge.
set -e
venv="${1:-benchvenv}"
here="$(cd "$(dirname "$0")/.." && pwd)"
python3 -m venv "$venv"
"$venv/bin/pip" install -q jax==0.10.2 jaxlib==0.10.2 threadpoolctl typing_extensions
"$venv/bin/pip" install -q --no-deps jax-md==0.2.29 flax msgpack absl-py rich pyyaml treescope optax \
    jraph e3nn-jax attrs sympy mpmath ml-collections
"$venv/bin/pip" install -q -e "$here[pardiso]"
"$venv/bin/python" -c "import jax_md, pipeline; print('jax-md peer ready:', '$venv')"
echo "run: $venv/bin/python $here/benchmarks/packing_benchmark.py"
