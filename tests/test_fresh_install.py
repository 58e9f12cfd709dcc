"""A fresh virtual environment with only ``pip install -e <repo>`` (no test extras) runs
``siloflow reproduce`` on a minimal plan to its report: what the package declares is all it needs."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
from test_reproduce import PLAN  # the reduced sweep: two apertures, 300 particles

ROOT = Path(__file__).parents[1]


@pytest.mark.slow
def test_a_fresh_install_reproduces_a_minimal_plan_to_its_report(tmp_path):
    env = tmp_path / "venv"
    clean = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}  # only the new one
    subprocess.run([sys.executable, "-m", "venv", str(env)], check=True, timeout=300, env=clean)
    install = subprocess.run([str(env / "bin" / "python"), "-m", "pip", "install", "-q", "-e", str(ROOT)],
                             capture_output=True, text=True, timeout=1800, env=clean)
    assert install.returncode == 0, install.stderr[-3000:]
    (tmp_path / "plan.toml").write_text(PLAN)
    out = tmp_path / "sweep"
    done = subprocess.run([str(env / "bin" / "siloflow"), "reproduce", "--plan", str(tmp_path / "plan.toml"),
                           "--out", str(out), "--workers", "1"], capture_output=True, text=True, timeout=3600,
                          cwd=tmp_path, env=clean)
    assert done.returncode == 0, (done.stdout[-3000:], done.stderr[-3000:])
    assert "Traceback" not in done.stderr
    report = out / "report.html"
    assert report.is_file() and "<html" in report.read_text(errors="replace").lower()
    assert any((out / "figures").iterdir())
