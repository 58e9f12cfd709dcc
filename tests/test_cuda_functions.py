"""The per-contact physics compiles as CUDA device functions (no GPU needed)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
from numba import types

from siloflow.geometry import silo
from siloflow.physics import contact, rotation

f64 = types.float64
SIGNATURES = {
    contact.contact_kinematics: types.UniTuple(f64, 6)(*[f64] * 18),
    contact.contact_force: types.UniTuple(f64, 9)(*[f64] * 16, types.boolean, types.boolean),
    rotation.advance_quaternion: types.UniTuple(f64, 4)(*[f64] * 8),
    silo.plate_contact: types.UniTuple(f64, 4)(*[f64] * 6),
    silo.cylinder_contact: types.UniTuple(f64, 4)(*[f64] * 6),
    silo.cone_contact: types.UniTuple(f64, 4)(*[f64] * 7, types.boolean),
    contact.law_at: types.UniTuple(f64, 5)(types.int64, types.float64[::1], f64),
}


def test_device_functions_agree_with_cpu_in_the_cuda_simulator():
    env = dict(os.environ, NUMBA_ENABLE_CUDASIM="1")
    here = Path(__file__).parent
    result = subprocess.run([sys.executable, str(here / "cuda_sim_check.py")], env=env, capture_output=True,
                            text=True, timeout=600, cwd=here)
    assert result.returncode == 0, result.stderr
    difference = float(result.stdout.split()[-1])
    assert difference < 1e-13


@pytest.mark.parametrize("function", list(SIGNATURES), ids=lambda f: f.__name__)
def test_device_functions_compile_to_ptx_for_sm90(function):
    from numba import cuda
    try:
        ptx, _ = cuda.compile_ptx(function, SIGNATURES[function], device=True, cc=(9, 0))
    except Exception as err:  # NVRTC missing: no CUDA compiler on this machine
        if "nvrtc" in str(err).lower():
            pytest.skip(f"no NVRTC library to compile PTX here: {err}")
        raise
    assert ".visible .func" in ptx and "sm_90" in ptx
