"""Bad input, third pass (issue 31): ``fedora data build --from`` and ``data inspect`` refuse data they cannot
store faithfully, in one line naming the file, the field and the value, with exit code 2 and nothing written."""

from __future__ import annotations

import re
from pathlib import Path

import h5py
import numpy as np
import pytest

from fedora_server.cli import main as fedora_main

OBS_DIM, ACT_DIM, ROWS = 11, 3, 300  # Hopper-v5


def hopper_arrays() -> dict[str, np.ndarray]:
    """Three whole episodes of 100 rows in D4RL's layout."""
    rng = np.random.default_rng(0)
    terminals = np.zeros(ROWS, dtype=bool)
    terminals[99::100] = True
    return {
        "observations": rng.standard_normal((ROWS, OBS_DIM)).astype(np.float32),
        "actions": rng.uniform(-1, 1, (ROWS, ACT_DIM)).astype(np.float32),
        "rewards": rng.standard_normal(ROWS).astype(np.float32),
        "terminals": terminals,
        "timeouts": np.zeros(ROWS, dtype=bool),
    }


def write_hdf5(path: Path, arrays: dict[str, np.ndarray]) -> Path:
    with h5py.File(path, "w") as file:
        for key, value in arrays.items():
            file.create_dataset(key, data=value)
    return path


def build_from(tmp_path: Path, source: Path) -> int:
    return fedora_main(
        [
            "data",
            "build",
            "Hopper-v5",
            "--spec",
            "expert=1",
            "--size",
            "100",
            "--out",
            str(tmp_path / "part"),
            "--datasets-dir",
            str(tmp_path / "minari"),
            "--from",
            f"expert={source}",
            "--no-progress",
        ]
    )


def test_valid_data_builds(tmp_path):
    assert build_from(tmp_path, write_hdf5(tmp_path / "d.hdf5", hopper_arrays())) == 0
    assert (tmp_path / "part" / "client_000.npz").is_file()


def with_field(field: str, value: np.ndarray) -> dict[str, np.ndarray]:
    return {**hopper_arrays(), field: value}


def huge_reward() -> np.ndarray:
    rewards = hopper_arrays()["rewards"].astype(np.float64)
    rewards[7] = 1e300  # finite as float64, inf as the float32 it is stored as
    return rewards


def terminals_as_bytes() -> np.ndarray:
    return np.array([b"True" if t else b"False" for t in hopper_arrays()["terminals"]])  # all True when cast


def actions_outside_bounds() -> np.ndarray:
    actions = hopper_arrays()["actions"]
    actions[5, 1] = 1e6  # Hopper's actions lie in [-1, 1]
    return actions


BAD_FIELDS = {
    "float64 reward 1e300": (
        "rewards",
        huge_reward,
        r"field 'rewards' contains NaN or Inf as float32 \(row 7: 1\.e\+300",
    ),
    "terminals as bytes": ("terminals", terminals_as_bytes, r"field 'terminals' has dtype \|S5; expected real numbers"),
    "complex observations": (
        "observations",
        lambda: hopper_arrays()["observations"].astype(np.complex64),
        r"field 'observations' has dtype complex64; expected real numbers",
    ),
    "actions outside the bounds": (
        "actions",
        actions_outside_bounds,
        r"field 'actions' holds 1e\+06 at row 5, column 1, outside the task's action "
        r"bounds \[-1, 1\]",
    ),
}


@pytest.mark.parametrize("case", list(BAD_FIELDS))
def test_data_build_from_refuses_a_field_it_cannot_store_faithfully(tmp_path, capsys, case):
    """Before: each of these built a partition and exited 0 (an inf reward, 300 one-step episodes, a dropped
    imaginary part, actions no policy could take)."""
    field, make, message = BAD_FIELDS[case]
    source = write_hdf5(tmp_path / "bad.hdf5", with_field(field, make()))
    assert build_from(tmp_path, source) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and str(source) in error
    assert re.search(message, error), error
    assert not (tmp_path / "part").exists()


def test_a_flag_of_numbers_other_than_zero_and_one_is_refused(tmp_path, capsys):
    source = write_hdf5(tmp_path / "bad.hdf5", with_field("timeouts", np.full(ROWS, 2.0)))
    assert fedora_main(["data", "inspect", str(source)]) == 2
    assert "field 'timeouts' holds 2.0 at row 0; a flag must be bool, 0 or 1" in capsys.readouterr().err


def test_a_declared_shape_the_file_does_not_hold_is_refused_before_reading(tmp_path, capsys):
    """Before: an 8 KB file declaring (10^10, 11) float64 over unwritten chunks made inspect and build try to
    allocate 820 GiB."""
    source = tmp_path / "huge.hdf5"
    arrays = hopper_arrays()
    with h5py.File(source, "w") as file:
        for key, value in arrays.items():
            if key == "observations":
                file.create_dataset(
                    key, shape=(10**10, OBS_DIM), dtype=np.float64, chunks=(1024, OBS_DIM), fillvalue=0.0
                )
            else:
                file.create_dataset(key, data=value)
    assert source.stat().st_size < 64 * 1024
    for command in (["data", "inspect", str(source)], None):
        assert (fedora_main(command) if command else build_from(tmp_path, source)) == 2
        error = capsys.readouterr().err.strip()
        assert len(error.splitlines()) == 1, error
        assert f"{source}: field 'observations' declares shape (10000000000, 11) float64" in error
    assert not (tmp_path / "part").exists()
