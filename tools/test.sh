#!/usr/bin/env bash
# Set up (venv + install) and run the default test suite (slow tests excluded), then the
# tests marked `numerics` (they compare different computation paths of one quantity) once
# more on a second OpenBLAS kernel, OPENBLAS_CORETYPE=Sandybridge, so that a tolerance that
# only holds for this machine's kernel fails here and not on someone else's CPU.
# Arguments go to both pytest runs (e.g. `bash tools/test.sh tests/test_simulator.py -x`).
# Exit status: non-zero if either run failed.
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/setup.sh
.venv/bin/python -m ruff check amb_env detectors agents scripts tests
.venv/bin/python -m mypy

status=0
.venv/bin/python -m pytest -m "not slow" -q "$@" || status=$?

# The second kernel: Sandybridge (AVX) runs on every x86-64 CPU with AVX, and the numpy/scipy
# wheels' OpenBLAS (DYNAMIC_ARCH) can be forced to it; elsewhere the run is skipped.
KERNEL=Sandybridge
has_avx() {
  grep -qw avx /proc/cpuinfo 2>/dev/null || sysctl -n machdep.cpu.features 2>/dev/null | grep -qw AVX1.0
}
loaded_kernels() {  # the kernel every OpenBLAS in the process reports, e.g. "Sandybridge"
  OPENBLAS_CORETYPE=$KERNEL .venv/bin/python -c "import numpy, scipy.linalg, threadpoolctl
print(' '.join(sorted({str(i.get('architecture')) for i in threadpoolctl.threadpool_info()
                       if i['internal_api'] == 'openblas'})))"
}
case "$(uname -m)" in
  x86_64 | amd64 | AMD64) arch_ok=1 ;;
  *) arch_ok=0 ;;
esac
if [ "$arch_ok" = 1 ] && has_avx; then
  got=$(loaded_kernels)
  if [ "$got" = "$KERNEL" ]; then
    echo "tools/test.sh: numerics tests again with OPENBLAS_CORETYPE=$KERNEL"
    # one BLAS thread, as the environments run (EnvConfig.blas_threads = 1): half the time on
    # a busy 2-core machine (about 15 s of CPU)
    rc=0
    OPENBLAS_CORETYPE=$KERNEL OPENBLAS_NUM_THREADS=1 .venv/bin/python -m pytest -m "numerics and not slow" -q "$@" \
      || rc=$?
    # 5: no numerics test among the selected ones (e.g. a file argument without any)
    if [ "$rc" != 0 ] && [ "$rc" != 5 ]; then status=$rc; fi
  else
    echo "tools/test.sh: skipping the $KERNEL rerun: OPENBLAS_CORETYPE=$KERNEL loads '${got:-no OpenBLAS}'" \
         "(not a DYNAMIC_ARCH OpenBLAS?)"
  fi
else
  echo "tools/test.sh: skipping the $KERNEL rerun of the numerics tests: it needs an x86-64 CPU with AVX," \
       "this is $(uname -m)$([ "$arch_ok" = 1 ] && echo " without AVX")"
fi
exit "$status"
