"""The machine a benchmark ran on: CPU model and vector flags, the kernels numpy and torch dispatch to,
which matmul paths run, and thread counts. Every benchmarks/bench_*.py prints it first, because the
figures only compare on the same kind of CPU (a bf16 matmul is fast with AMX only: 8.6 ms on a
Xeon, 23.7 ms on an EPYC for the same DDPG update).

    from benchmarks.machine import print_machine
    print_machine()
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from tests.golden import cpu_flags, cpu_model, numpy_simd  # noqa: E402

# One fp32 and one bf16 matmul in a child with the libraries' verbose logs on: OpenBLAS names the
# core it picked at load, MKL (torch's fp32 GEMM) the CPU path it takes, oneDNN (torch's bf16
# matmul) its ISA and the kernel that ran (e.g. brg_matmul:avx512_core_amx).
_PROBE = (
    "import numpy as np, torch\n"
    "a = np.ones((64, 64)); a @ a\n"
    "x = torch.ones(64, 64); x @ x\n"
    "y = x.to(torch.bfloat16); y @ y\n"
)


def _probe() -> dict[str, str]:
    env = {**os.environ, "OPENBLAS_VERBOSE": "2", "MKL_VERBOSE": "1", "ONEDNN_VERBOSE": "1"}
    try:
        out = subprocess.run(
            [sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=120
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        return {"probe": f"failed: {exc}"}
    text = out.stdout + out.stderr
    found: dict[str, str] = {}
    if m := re.search(r"Core: (\S+)", text):
        found["numpy BLAS (OpenBLAS) core"] = m.group(1)
    if m := re.search(r"MKL_VERBOSE oneMKL [^\n]*? for (.*?processors)", text):
        found["torch fp32 GEMM (MKL)"] = m.group(1)
    if m := re.search(r"onednn_verbose,[^\n]*info,cpu,isa:([^\n]*)", text):
        found["oneDNN ISA"] = m.group(1).strip()
    if m := re.search(r"onednn_verbose,[^\n]*exec,cpu,matmul,([^,\n]*)", text):
        found["torch bf16 matmul"] = f"oneDNN {m.group(1)}"
    else:  # torch hands bf16 matmuls to oneDNN only on CPUs with AVX512-BF16 or AMX
        fast = [f for f in cpu_flags() if f in ("amx_bf16", "avx512_bf16")]
        found["torch bf16 matmul"] = (
            f"oneDNN ({', '.join(fast)}; from the CPU flags, its log was silent)"
            if fast
            else "ATen's own kernel (no AVX512-BF16 or AMX: slow)"
        )
    if out.returncode != 0:
        found["probe"] = f"exit {out.returncode}: {text.strip().splitlines()[-1:]}"
    return found


def machine_lines() -> list[str]:
    import numpy as np

    simd = numpy_simd()
    lines = [
        f"cpu: {cpu_model()}, {os.cpu_count()} logical cores; flags: {' '.join(cpu_flags()) or '-'}",
        f"numpy {np.__version__}: dispatches {' '.join(simd['baseline'] + simd['used'])}"
        + (f", not {' '.join(simd['not_used'])}" if simd["not_used"] else ""),
    ]
    try:
        import torch

        lines.append(
            f"torch {torch.__version__}: ATen {torch.backends.cpu.get_cpu_capability()}, "
            f"{torch.get_num_threads()} threads ({torch.get_num_interop_threads()} inter-op), "
            f"MKL {torch.backends.mkl.is_available()}, oneDNN {torch.backends.mkldnn.is_available()}"
        )
    except ImportError:
        lines.append("torch: not installed")
    for var in ("NPY_DISABLE_CPU_FEATURES", "ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "OMP_NUM_THREADS"):
        if os.environ.get(var):
            lines.append(f"{var}={os.environ[var]}")
    lines.extend(f"{k}: {v}" for k, v in _probe().items())
    return lines


def print_machine() -> None:
    """Print the machine block, each line prefixed `machine: `, before a benchmark's figures."""
    for line in machine_lines():
        print(f"machine: {line}", flush=True)


if __name__ == "__main__":
    print_machine()
