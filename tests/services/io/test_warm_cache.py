"""The folder of arrays the workers share (services.io.warm_cache)."""

import subprocess
import sys
import time

import numpy as np
import pytest

from services.io.warm_cache import ArrayCache, code_salt
from tests.conftest import REPO


def _arrays(seed=0):
    rng = np.random.default_rng(seed)
    return {"a": rng.integers(0, 255, (4, 5, 3), dtype=np.uint8), "names": np.array(["cam0", "cam1"])}


def test_an_entry_comes_back_as_it_was_kept_and_only_under_its_key_and_salt(tmp_path):
    cache = ArrayCache(tmp_path, salt="code 1")
    made = []

    def make():
        made.append(1)
        return _arrays()

    first = cache.get_or_make("lookup", "rig A", make)
    again = cache.get_or_make("lookup", "rig A", make)
    assert len(made) == 1
    for name, arr in _arrays().items():
        np.testing.assert_array_equal(first[name], arr)
        np.testing.assert_array_equal(again[name], arr)
        assert again[name].dtype == arr.dtype
    # another key, kind or code salt is another entry
    assert cache.load("lookup", "rig B") is None
    assert cache.load("empty_scene", "rig A") is None
    assert ArrayCache(tmp_path, salt="code 2").load("lookup", "rig A") is None
    assert ArrayCache(tmp_path, salt="code 1").load("lookup", "rig A") is not None


def test_an_unreadable_entry_is_made_again_and_replaced(tmp_path):
    cache = ArrayCache(tmp_path)
    cache.save("lookup", "k", _arrays(1))
    path = cache.path("lookup", "k")
    path.write_bytes(path.read_bytes()[:100])  # cut short: a crash mid-write of an older version, a full disk
    assert cache.load("lookup", "k") is None
    out = cache.get_or_make("lookup", "k", lambda: _arrays(2))
    np.testing.assert_array_equal(out["a"], _arrays(2)["a"])
    np.testing.assert_array_equal(cache.load("lookup", "k")["a"], _arrays(2)["a"])
    assert not list(path.parent.glob("*.tmp"))


def test_each_kind_keeps_its_most_recently_used_entries(tmp_path):
    cache = ArrayCache(tmp_path, keep=2)
    cache.save("lookup", "old", _arrays())
    time.sleep(0.02)
    cache.save("lookup", "used", _arrays())
    time.sleep(0.02)
    assert cache.load("lookup", "old") is not None  # used again: now the most recent
    time.sleep(0.02)
    cache.save("lookup", "new", _arrays())
    assert cache.load("lookup", "used") is None
    assert cache.load("lookup", "old") is not None and cache.load("lookup", "new") is not None
    cache.save("empty_scene", "other kind", _arrays())
    assert cache.load("lookup", "old") is not None
    with pytest.raises(ValueError, match="keep"):
        ArrayCache(tmp_path, keep=0)
    with pytest.raises(ValueError, match="kind"):
        cache.path("../x", "k")


MAKER = """
import sys, time
from pathlib import Path
import numpy as np
from services.io.warm_cache import ArrayCache
folder, go = sys.argv[1], Path(sys.argv[2])
cache = ArrayCache(folder)
def make():
    print("making", flush=True)
    while not go.exists():  # the test lets the first maker finish once the others are asking
        time.sleep(0.05)
    return {"a": np.arange(6)}
print("asking", flush=True)
out = cache.get_or_make("lookup", "shared", make)
print("got", out["a"].tolist(), flush=True)
"""


def test_processes_asking_at_once_make_an_entry_once(tmp_path):
    """Real processes: the first to ask makes the entry while holding its lock; the others wait and load it."""
    go = tmp_path / "go"

    def start():
        return subprocess.Popen(
            [sys.executable, "-c", MAKER, str(tmp_path / "cache"), str(go)], cwd=REPO, stdout=subprocess.PIPE, text=True
        )

    first = start()
    assert first.stdout.readline().strip() == "asking"
    assert first.stdout.readline().strip() == "making"
    others = [start() for _ in range(2)]
    for p in others:
        assert p.stdout.readline().strip() == "asking"
    time.sleep(0.5)  # without the lock they would be making their own now
    go.touch()
    outs = [first.communicate(timeout=60)[0]] + [p.communicate(timeout=60)[0] for p in others]
    assert all(o.splitlines() == ["got [0, 1, 2, 3, 4, 5]"] for o in outs)


def test_the_code_salt_changes_with_the_code(tmp_path, monkeypatch):
    pkg = tmp_path / "saltpkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "mod.py").write_text("X = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    before = code_salt(["saltpkg"])
    assert code_salt(["saltpkg"]) == before
    (pkg / "mod.py").write_text("X = 2\n")
    assert code_salt(["saltpkg"]) != before
    with pytest.raises(ValueError, match="no package"):
        code_salt(["no_such_package_here"])
