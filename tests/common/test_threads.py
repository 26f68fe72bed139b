"""The BLAS thread limit set at a process's entry."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from common.threads import THREAD_VARIABLES, limit_blas_threads


def test_the_limit_fills_unset_variables_and_keeps_the_users(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in THREAD_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "2")
    limit_blas_threads()
    assert os.environ["OPENBLAS_NUM_THREADS"] == "2"
    assert all(os.environ[name] == "1" for name in THREAD_VARIABLES if name != "OPENBLAS_NUM_THREADS")


def test_the_station_command_sets_it_before_numpy_loads() -> None:
    code = (
        f"import os, sys\nfor n in {THREAD_VARIABLES!r}: os.environ.pop(n, None)\nimport station.cli\n"
        "print('numpy' in sys.modules, os.environ['OPENBLAS_NUM_THREADS'])\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60)
    assert out.stdout.split() == ["False", "1"]


def test_a_library_call_limits_blas_only_where_nothing_was_set() -> None:
    code = (
        f"import os\nfor n in {THREAD_VARIABLES!r}: os.environ.pop(n, None)\n"
        "import numpy\nfrom threadpoolctl import threadpool_info\nfrom common.threads import blas_threads_limited\n"
        "def blas(): return [i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas']\n"
        "before = blas()\nwith blas_threads_limited(): inside = blas()\n"
        "os.environ['OPENBLAS_NUM_THREADS'] = '1'\nwith blas_threads_limited(): kept = blas()\n"
        "print(inside == [1] * len(before), blas() == before, kept == before)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60)
    assert out.stdout.split() == ["True", "True", "True"]
