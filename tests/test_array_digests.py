"""`cbev array-digests`: which prepared aerial arrays are byte-identical (Table 6's metric-size chain is
then the default's and is not trained twice)."""
import json
import subprocess
import sys

import numpy as np
import pytest

from cbev.data.prepare import AERIAL_ARRAYS, array_digests
from cbev.errors import DataError
from conftest import cli_env


def _write(folder, arrays):
    folder.mkdir(parents=True, exist_ok=True)
    for name, array in zip(AERIAL_ARRAYS, arrays):
        np.save(folder / f"{name}.npy", array)


def test_equal_arrays_have_equal_digests_and_one_pixel_tells_them_apart(tmp_path):
    a = np.random.default_rng(0).integers(0, 256, (5, 8, 8, 3), dtype=np.uint8)
    b = a.copy()
    b[4, 7, 7, 2] ^= 1
    _write(tmp_path / "same", [a, a.copy(), a.copy()])
    _write(tmp_path / "other", [a, a.copy(), b])
    same, other = array_digests(tmp_path / "same"), array_digests(tmp_path / "other")
    assert set(same) == set(AERIAL_ARRAYS) and len(set(same.values())) == 1
    assert other["aerial_stage1"] == other["aerial_stage2"] != other["aerial_cross"]
    # The header counts too: the same bytes in another shape are another array.
    _write(tmp_path / "shape", [a, a.reshape(5, 8, 24, 1), a])
    assert len(set(array_digests(tmp_path / "shape").values())) == 2


def test_cli_writes_the_digests_and_names_a_missing_array(tmp_path):
    a = np.zeros((2, 4, 4, 3), dtype=np.uint8)
    _write(tmp_path / "p", [a, a, a])
    out = tmp_path / "digests.json"
    cmd = [sys.executable, "-m", "cbev", "array-digests", "--prepared", str(tmp_path / "p"), "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=cli_env())
    assert proc.returncode == 0, proc.stderr
    assert json.loads(out.read_text()) == array_digests(tmp_path / "p")
    assert "byte-identical" in proc.stdout
    (tmp_path / "p" / "aerial_cross.npy").unlink()
    out.unlink()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=cli_env())
    assert proc.returncode == 2 and "aerial_cross.npy" in proc.stderr
    assert not out.exists()
    with pytest.raises(DataError, match="aerial_cross.npy"):
        array_digests(tmp_path / "p")
