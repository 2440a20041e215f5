"""binvox: exact round trips, the real files written by the binvox tool, and broken files."""

from pathlib import Path

import numpy as np
import pytest

from recon.core.contracts.errors import DataError, ShapeError
from recon.core.outputs.binvox import read_binvox, write_binvox

FIXTURES = Path(__file__).resolve().parents[2] / "shared" / "fixtures" / "binvox"


def fixture(name: str) -> Path:
    path = FIXTURES / name
    if not path.exists():
        pytest.skip(f"binvox fixture {path} is absent (it lives in ../shared next to the repository)")
    return path


def structured_grid(res: int) -> np.ndarray:
    """A sphere plus an off-centre box: long runs (over 255) and short ones, asymmetric in x, y, z."""
    c = (np.indices((res,) * 3) + 0.5) / res - 0.5
    grid = (c**2).sum(axis=0) < 0.3**2
    grid[: res // 4, res // 2 :, : res // 8] = True
    return grid


@pytest.mark.parametrize("res", [32, 64, 128])
@pytest.mark.parametrize("kind", ["random", "structured", "empty", "full"])
def test_write_read_round_trip_is_exact(tmp_path, res, kind):
    rng = np.random.default_rng(res)
    grid = {
        "random": lambda: rng.random((res,) * 3) < 0.5,
        "structured": lambda: structured_grid(res),
        "empty": lambda: np.zeros((res,) * 3, bool),
        "full": lambda: np.ones((res,) * 3, bool),
    }[kind]()
    path = tmp_path / "grid.binvox"
    write_binvox(path, grid, translate=(0.25, -1.5, 3.0), scale=0.75)
    back = read_binvox(path)
    assert back.voxels.dtype == bool and back.voxels.shape == (res,) * 3
    assert np.array_equal(back.voxels, grid)
    assert back.dims == (res,) * 3
    assert back.translate == (0.25, -1.5, 3.0) and back.scale == 0.75


def test_data_order_is_x_then_z_then_y_fastest(tmp_path):
    grid = np.zeros((4, 4, 4), bool)
    grid[1, 2, 3] = True  # flat index x*16 + z*4 + y = 16 + 12 + 2 = 30
    path = tmp_path / "one.binvox"
    write_binvox(path, grid)
    data = path.read_bytes().split(b"data\n", 1)[1]
    assert list(data) == [0, 30, 1, 1, 0, 64 - 31]


def test_runs_longer_than_255_are_split(tmp_path):
    path = tmp_path / "full.binvox"
    write_binvox(path, np.ones((8, 8, 8), bool))  # 512 = 255 + 255 + 2
    assert list(path.read_bytes().split(b"data\n", 1)[1]) == [1, 255, 1, 255, 1, 2]


@pytest.mark.parametrize(
    "name, translate, scale, occupied, lo, hi",
    [
        ("chair.binvox", (0.0, 0.0, 0.0), 41.133, 1002, (0, 0, 0), (12, 14, 31)),
        ("8a85.binvox", (1131.81, 21.398, -1.6942), 30.206, 14382, (0, 0, 0), (31, 28, 31)),
    ],
)
def test_reads_files_written_by_the_binvox_tool(tmp_path, name, translate, scale, occupied, lo, hi):
    path = fixture(name)
    vox = read_binvox(path)
    assert vox.dims == (32, 32, 32)
    assert vox.translate == pytest.approx(translate) and vox.scale == pytest.approx(scale)
    assert vox.voxels.shape == (32, 32, 32) and int(vox.voxels.sum()) == occupied
    idx = np.argwhere(vox.voxels)
    assert tuple(idx.min(axis=0)) == lo and tuple(idx.max(axis=0)) == hi
    # Our writer produces the tool's own bytes for these files.
    copy = tmp_path / name
    write_binvox(copy, vox.voxels, vox.translate, vox.scale)
    assert copy.read_bytes() == path.read_bytes()


def broken(tmp_path, content: bytes) -> Path:
    path = tmp_path / "broken.binvox"
    path.write_bytes(content)
    return path


HEADER = b"#binvox 1\ndim 2 2 2\ntranslate 0 0 0\nscale 1\ndata\n"


@pytest.mark.parametrize(
    "content, message",
    [
        (b"solid cube\nfacet normal 0 0 1\n", "not a binvox file"),
        (b"#binvox 2\ndim 2 2 2\ndata\n\x00\x08", "version"),
        (b"#binvox 1\ntranslate 0 0 0\ndata\n\x00\x08", "no 'dim'"),
        (b"#binvox 1\ndim 2 2 x\ndata\n\x00\x08", "unreadable"),
        (b"#binvox 1\ndim 2 2 4\ndata\n" + bytes([0, 16]), "not cubic"),
        (b"#binvox 1\ndim 2 2 2\ncolour red\ndata\n\x00\x08", "unknown binvox header"),
        (HEADER + bytes([0, 4, 1]), "odd number"),
        (HEADER + bytes([0, 4, 1, 3]), "truncated"),
        (HEADER + bytes([0, 4, 1, 5]), "too long"),
        (HEADER + bytes([0, 8, 1, 0]), "length 0"),
        (HEADER + bytes([2, 8]), "other than 0 and 1"),
    ],
)
def test_broken_files_raise_data_error_naming_the_file(tmp_path, content, message):
    path = broken(tmp_path, content)
    with pytest.raises(DataError, match=message) as err:
        read_binvox(path)
    assert str(path) in str(err.value)


def test_missing_file_raises_data_error(tmp_path):
    path = tmp_path / "nowhere.binvox"
    with pytest.raises(DataError, match="cannot read") as err:
        read_binvox(path)
    assert str(path) in str(err.value) and isinstance(err.value.__cause__, OSError)


def test_write_refuses_a_non_cubic_grid(tmp_path):
    with pytest.raises(ShapeError, match="cubic"):
        write_binvox(tmp_path / "x.binvox", np.zeros((4, 4, 8), bool))
