"""Tiered batch scoring (``skydrift.tiered``): interpreted on a cold compile cache for short jobs.

What matters: the interpreted twin is the kernel's own source with nothing compiled, it gives
the compiled numbers bit for bit, ``auto`` switches to the compiled kernel once the interpreted
work reaches the break-even (and at once when the compiled code is ready), and numba's cache
index is read correctly (a function compiled with ``cache=True`` in one process is "ready" in
the next, and not before).
"""

from __future__ import annotations

import inspect
import subprocess
import sys
import textwrap
from dataclasses import replace

import numpy as np
import pytest

from skydrift import kernel, tiered
from skydrift.detector import StabilityDriftDetector

from .flights import default_profile, nominal


@pytest.fixture(scope="module")
def profile():
    return default_profile()


def test_the_twin_is_the_kernels_source_left_uncompiled():
    twin = tiered.interpreted_kernel()
    assert twin is not kernel and twin is tiered.interpreted_kernel()  # loaded once
    assert twin.__file__ == kernel.__file__
    for name in ("run", "step", "predict", "consistency", "window_push", "exact_sum"):
        fn = getattr(twin, name)
        assert inspect.isfunction(fn), name  # a plain function, not a numba dispatcher
        assert fn.__globals__ is twin.__dict__  # it calls the twin's functions, never the compiled ones
    assert twin.N_OUT == kernel.N_OUT and twin.SRC_AT == kernel.SRC_AT


@pytest.mark.skipif(not hasattr(kernel.run, "signatures"), reason="NUMBA_DISABLE_JIT=1: there is no compiled form")
def test_interpreted_and_compiled_give_the_same_numbers(profile, monkeypatch):
    f = nominal(11, 400)
    acc = f.accel_frd_m_s2.copy()
    acc[200:, 0] += np.linspace(0.0, 3.0, len(f) - 200)
    f = replace(f, accel_frd_m_s2=acc)
    monkeypatch.setenv(tiered.ENV, "interpreted")
    slow = StabilityDriftDetector(profile).run(f)
    monkeypatch.setenv(tiered.ENV, "compiled")
    fast = StabilityDriftDetector(profile).run(f)
    assert kernel.run.signatures  # the compiled form did run
    for name in ("divergence", "sd", "residuals", "group_sd", "group_excess", "excess", "raw_excess", "statistic", "corrections"):
        np.testing.assert_array_equal(getattr(slow, name), getattr(fast, name), err_msg=name)
    assert [w.to_dict() for w in slow.warnings] == [w.to_dict() for w in fast.warnings]
    assert slow.warnings  # the ramp is detected, so the events compared are not an empty list


def test_auto_runs_interpreted_until_a_batch_would_pass_the_break_even_then_compiled(monkeypatch):
    monkeypatch.delenv(tiered.ENV, raising=False)
    monkeypatch.setattr(tiered, "compiled_ready", lambda: False)
    monkeypatch.setattr(tiered, "_interpreted_transitions", 0)
    monkeypatch.setattr(tiered, "BREAK_EVEN_TRANSITIONS", 1000)
    twin = tiered.interpreted_kernel()
    assert tiered.batch_kernel(600) is twin
    assert tiered.interpreted_transitions() == 600
    assert tiered.batch_kernel(399) is twin  # 600 + 399 < 1000: still interpreted
    assert tiered.interpreted_transitions() == 999
    assert tiered.batch_kernel(1) is kernel  # 999 + 1 reaches the break-even: compiled
    assert tiered.batch_kernel(5) is kernel
    assert tiered.interpreted_transitions() == 999  # compiled batches are not counted
    monkeypatch.setattr(tiered, "_interpreted_transitions", 0)
    assert tiered.batch_kernel(1000) is kernel  # one batch as long as the break-even: compiled at once


def test_auto_runs_compiled_at_once_when_the_compiled_code_is_ready(monkeypatch):
    monkeypatch.delenv(tiered.ENV, raising=False)
    monkeypatch.setattr(tiered, "compiled_ready", lambda: True)
    monkeypatch.setattr(tiered, "_interpreted_transitions", 0)
    assert tiered.batch_kernel(10) is kernel
    assert tiered.interpreted_transitions() == 0


def test_the_mode_is_read_from_the_environment_and_a_wrong_one_is_an_error(monkeypatch):
    monkeypatch.setenv(tiered.ENV, " Interpreted ")
    assert tiered.batch_kernel(1) is tiered.interpreted_kernel()
    monkeypatch.setenv(tiered.ENV, "compiled")
    assert tiered.batch_kernel(1) is kernel
    monkeypatch.setenv(tiered.ENV, "fast")
    with pytest.raises(ValueError, match=r"SKYDRIFT_KERNEL='fast': expected one of auto, compiled, interpreted"):
        tiered.batch_kernel(1)


_PROBE = """
import sys
sys.path.insert(0, sys.argv[1])
import probe_mod
from skydrift import tiered
tiered.kernel = probe_mod  # compiled_ready looks at kernel.run
print(tiered.compiled_ready(), end=" ")
probe_mod.run(2.0)
print(tiered.compiled_ready())
"""


@pytest.mark.skipif(not hasattr(kernel.run, "signatures"), reason="NUMBA_DISABLE_JIT=1: nothing is compiled")
def test_numbas_cache_index_is_read(tmp_path):
    (tmp_path / "probe_mod.py").write_text(textwrap.dedent("""
        import numba

        @numba.njit(cache=True)
        def run(x):
            return x * 2.0
    """))
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "cache"), "PATH": "/usr/bin:/bin"}

    def probe() -> str:
        out = subprocess.run([sys.executable, "-c", _PROBE, str(tmp_path)], capture_output=True, text=True,
                             timeout=120, env=env, check=True)
        return out.stdout.strip()

    # first process: nothing cached, then compiled in-process; second: found in the cache before any call
    assert probe() == "False True"
    assert probe() == "True True"
    (tmp_path / "probe_mod.py").write_text((tmp_path / "probe_mod.py").read_text() + "\n# edited\n")
    assert probe() == "False True"  # the source changed: the cached code is stale


_PREPARE = """
import sys
from skydrift import kernel, tiered
from skydrift.profile import VehicleProfile
from skydrift.detector import StabilityDriftDetector
det = StabilityDriftDetector(VehicleProfile.load(sys.argv[1]))
before = tiered.compiled_ready("step")
det.prepare()
print(before, len(kernel.step.signatures), det.n_samples, det.window_fill)
"""


@pytest.mark.skipif(not hasattr(kernel.run, "signatures"), reason="NUMBA_DISABLE_JIT=1: nothing is compiled")
def test_prepare_compiles_the_streaming_step_without_touching_the_detector(profile, tmp_path):
    """In a fresh process on an empty cache: the step is not ready, ``prepare`` compiles the one
    signature ``update`` uses (a first ``update`` then compiles nothing more), and the detector has
    seen no sample."""
    path = tmp_path / "profile.json"
    profile.save(path)
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "cache"), "PATH": "/usr/bin:/bin"}
    out = subprocess.run([sys.executable, "-c", _PREPARE + "det.update(__import__('skydrift.synthetic', fromlist=['x'])"
                          ".model_flight(3, seed=1).sample(0)); print(len(kernel.step.signatures))", str(path)],
                         capture_output=True, text=True, timeout=300, env=env, check=True)
    assert out.stdout.split() == ["False", "1", "0", "0.0", "1"]
