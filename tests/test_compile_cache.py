"""XLA's persistent compilation cache changes seconds, never numbers.

The batch gives every job ``TF_XLA_FLAGS=--tf_xla_persistent_cache_directory=...`` (``gaitlib.common.xla_cache``),
so that a job loads the epochs an earlier job compiled. The same training is run in three fresh processes:
without the cache, with an empty cache (it compiles and stores), and with that cache filled (it loads). Every
file a seed writes that holds a number must be byte-identical across the three.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

from conftest import REPO

TRAIN = ("import os\n"
         "from gaitlib.common.xla_cache import with_xla_cache\n"
         "os.environ.update(with_xla_cache(dict(os.environ)))\n"
         "print('TF_XLA_FLAGS=' + os.environ.get('TF_XLA_FLAGS', ''))\n"
         "from gaitlib.study.training import train_run\n"
         "train_run('', {out!r}, 1, 'gru', 'proposed', 'smoke', seeds=[1], resume=False)\n")
COMPARED = ("history.csv", "predictions.csv", "errors.csv", "surface.csv", "continuity.csv", "controller.npz")


def _train(out, cache) -> str:
    env = {k: v for k, v in os.environ.items() if k != "TF_XLA_FLAGS"}
    env["GAITLIB_XLA_CACHE"] = str(cache) if cache else "off"
    result = subprocess.run([sys.executable, "-c", TRAIN.format(out=str(out))], cwd=REPO, env=env,
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-3000:]
    return result.stdout


def test_trained_numbers_are_bit_identical_with_and_without_the_cache(synthetic_outputs, tmp_path, child_processes):
    source, _ = synthetic_outputs
    cache = tmp_path / "xla"
    folders = {}
    for name, with_cache in (("none", None), ("cold", cache), ("warm", cache)):
        out = tmp_path / name
        shutil.copytree(source / "data", out / "data")
        printed = _train(out, with_cache)
        assert ("tf_xla_persistent_cache_directory" in printed) == (with_cache is not None)
        folders[name] = out / "runs" / "case1" / "gru-proposed" / "seed1"
        if name == "cold":
            stored = sorted(p.name for p in cache.rglob("*") if p.is_file())
            assert stored, "the cold run stored no compiled program: the cache was not used"
    assert sorted(p.name for p in cache.rglob("*") if p.is_file()) == stored, "the warm run compiled anew"
    for name in COMPARED:
        reference = (folders["none"] / name).read_bytes()
        for run in ("cold", "warm"):
            assert (folders[run] / name).read_bytes() == reference, f"{name} differs with the {run} cache"
