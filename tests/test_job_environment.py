"""The environment every training process starts with: the study's CPU pins (``common.cpu_pins``) and thread counts
(``common.threads``), as the batch gives a job (``Runner._environment``) and the seed pool its workers
(``seed_pool._environment``), unless ``GAITLIB_CPU_PINS=off``; and XLA's compile cache, one folder per setting that
changes what XLA compiles (``common.xla_cache``), the pins included."""

from __future__ import annotations

import os
from unittest import mock

import pytest

from gaitlib.common.cpu_pins import CPU_PINS, PINS_VARIABLE, with_cpu_pins
from gaitlib.common.threads import THREAD_VARIABLES
from gaitlib.common.xla_cache import XLA_CACHE_FLAG, XLA_CACHE_VARIABLE, with_xla_cache, xla_cache_dir

OWN_FLAG = "--xla_cpu_enable_fast_math=false"  # an XLA flag of the user's own: kept beside the pins
OTHER_ISA = "--xla_cpu_max_isa=AVX512"         # the user's value of the flag the study pins: replaced by the pin
SHELL_THREADS = "7"                            # the user's thread counts: replaced by the study's


@pytest.fixture
def shell(monkeypatch, tmp_path):
    """``os.environ`` as a user's shell might hold it when the batch starts: none of the pins (the test suite's
    own, set at collection, removed), other thread counts, XLA flags of its own, the XLA cache under tmp_path."""
    for name in (*CPU_PINS, PINS_VARIABLE, "TF_XLA_FLAGS"):
        monkeypatch.delenv(name, raising=False)
    for name in THREAD_VARIABLES:
        monkeypatch.setenv(name, SHELL_THREADS)
    monkeypatch.setenv("XLA_FLAGS", f"{OWN_FLAG} {OTHER_ISA}")
    monkeypatch.setenv(XLA_CACHE_VARIABLE, str(tmp_path / "xla"))
    return tmp_path


def assert_pinned(env: dict[str, str], threads: int) -> None:
    """Every pin of CPU_PINS (XLA's among the flags already there, in place of the user's value of the same flag),
    and every thread pool at the study's count."""
    for name, value in CPU_PINS.items():
        if name == "XLA_FLAGS":
            flags = env[name].split()
            assert set(value.split()) <= set(flags), (value, flags)
            assert OWN_FLAG in flags and OTHER_ISA not in flags, flags
        else:
            assert env.get(name) == value, name
    assert {name: env.get(name) for name in THREAD_VARIABLES} == dict.fromkeys(THREAD_VARIABLES, str(threads))


def assert_unpinned(env: dict[str, str], threads: int) -> None:
    """No pin (XLA's flags as the user set them), the thread pools still at the study's count."""
    assert not {name for name in CPU_PINS if name != "XLA_FLAGS"} & set(env)
    assert env["XLA_FLAGS"].split() == [OWN_FLAG, OTHER_ISA]
    assert {name: env.get(name) for name in THREAD_VARIABLES} == dict.fromkeys(THREAD_VARIABLES, str(threads))


def cache_folder(env: dict[str, str]) -> str:
    """The compile cache's folder that ``TF_XLA_FLAGS`` names."""
    flags = [flag for flag in env.get("TF_XLA_FLAGS", "").split() if flag.startswith(XLA_CACHE_FLAG + "=")]
    assert len(flags) == 1, env.get("TF_XLA_FLAGS")
    return flags[0].split("=", 1)[1]


def test_a_batch_job_gets_the_pins_the_threads_and_a_cache_keyed_by_them(shell, study):
    from gaitlib.study.runner import Runner

    shell_env = dict(os.environ)
    env = Runner(shell / "outputs", "gaitlib", 2, force=False)._environment()
    assert_pinned(env, study.training_threads)
    assert dict(os.environ) == shell_env  # the job's, not the batch's own
    folder = cache_folder(env)
    assert folder == str(xla_cache_dir(env)) and folder != str(xla_cache_dir(shell_env))
    # a cluster's job names its own cache, on its worker: the pins and the threads all the same
    clustered = Runner(shell / "outputs", "gaitlib", 2, force=False, client=object())._environment()
    assert_pinned(clustered, study.training_threads)
    assert XLA_CACHE_FLAG not in clustered.get("TF_XLA_FLAGS", "")


def test_pins_off_leave_them_out_of_a_batch_job(shell, study, monkeypatch):
    from gaitlib.study.runner import Runner

    monkeypatch.setenv(PINS_VARIABLE, "off")
    env = Runner(shell / "outputs", "gaitlib", 1, force=False)._environment()
    assert_unpinned(env, study.training_threads)
    assert cache_folder(env) == str(xla_cache_dir(dict(os.environ)))  # the cache of the unpinned settings


@pytest.mark.parametrize("pins", ["on", "off"])
def test_the_seed_pools_workers_get_the_batchs_environment(shell, study, monkeypatch, pins):
    """``seed_pool._environment`` sets this process's environment, which its spawned workers inherit: tried on a
    copy of ``os.environ`` that is put back afterwards."""
    from gaitlib.experiments import seed_pool

    if pins == "off":
        monkeypatch.setenv(PINS_VARIABLE, "off")
    shell_env = dict(os.environ)
    with mock.patch.dict(os.environ):
        seed_pool._environment()
        workers = dict(os.environ)
    assert dict(os.environ) == shell_env  # put back
    (assert_pinned if pins == "on" else assert_unpinned)(workers, study.training_threads)
    assert cache_folder(workers) == str(xla_cache_dir(workers))


# ---- the compile cache's key -------------------------------------------------------------------------------------

@pytest.fixture
def compile_env(tmp_path) -> dict[str, str]:
    return {XLA_CACHE_VARIABLE: str(tmp_path / "xla"), "XLA_FLAGS": OWN_FLAG,
            "TF_XLA_FLAGS": "--tf_xla_enable_lazy_compilation=false", "PATH": "/usr/bin"}


def test_the_same_settings_give_the_same_cache_folder(compile_env, tmp_path):
    folder = xla_cache_dir(compile_env)
    assert folder.parent == tmp_path / "xla" and folder == xla_cache_dir(dict(compile_env))
    assert xla_cache_dir({**compile_env, "PATH": "/bin", "HOME": "/elsewhere"}) == folder  # not a compile setting
    cached = {**compile_env, "TF_XLA_FLAGS": f"{compile_env['TF_XLA_FLAGS']} {XLA_CACHE_FLAG}=/some/folder"}
    assert xla_cache_dir(cached) == folder  # the cache's own flag names the folder, it is not in its key


@pytest.mark.parametrize("name, value", [
    ("XLA_FLAGS", f"{OWN_FLAG} --xla_cpu_use_thunk_runtime=false"),     # another XLA flag
    ("XLA_FLAGS", ""),                                                 # none
    ("TF_XLA_FLAGS", "--tf_xla_enable_lazy_compilation=true"),         # another TensorFlow XLA flag
    *((pin, f"{value}-changed") for pin, value in CPU_PINS.items()),   # each pin variable, to another value
])
def test_a_change_to_what_xla_compiles_gives_a_new_cache_folder(compile_env, name, value):
    pinned = with_cpu_pins(compile_env)
    assert xla_cache_dir({**pinned, name: value}) != xla_cache_dir(pinned)


@pytest.mark.parametrize("pin", sorted(CPU_PINS))
def test_a_pin_set_or_removed_gives_a_new_cache_folder(compile_env, pin):
    pinned = with_cpu_pins(compile_env)
    without = {k: v for k, v in pinned.items() if k != pin}
    assert xla_cache_dir(without) != xla_cache_dir(pinned)


def test_the_cache_a_pinned_environment_names_is_keyed_by_its_pins(compile_env):
    pinned = with_cpu_pins(compile_env)
    named = with_xla_cache(pinned)
    folder = cache_folder(named)
    assert named["TF_XLA_FLAGS"].startswith(compile_env["TF_XLA_FLAGS"] + " ")  # the flags there are kept
    assert folder == str(xla_cache_dir(pinned)) and os.path.isdir(folder)
    assert folder != str(xla_cache_dir(compile_env))  # not the unpinned settings' folder
    other = with_cpu_pins(compile_env, {"ONEDNN_MAX_CPU_ISA": "AVX512_CORE", "XLA_FLAGS": "--xla_cpu_max_isa=AVX512"})
    assert cache_folder(with_xla_cache(other)) != folder  # nor that of other pins
    assert with_xla_cache(named) == named  # named once: a second call keeps the folder
