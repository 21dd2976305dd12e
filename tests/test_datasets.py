"""Dataset files: one clear error naming the file and the field; atomic writes."""

from __future__ import annotations

import numpy as np
import pytest

from common.data.transitions import (
    DATASET_FIELDS,
    DatasetError,
    check_matches_model,
    load_npz,
    save_npz,
)
from common.runs.benchmark import synthetic_dataset


def write(path, **changes):
    arrays = {f: getattr(synthetic_dataset(20, 3, 1), f) for f in DATASET_FIELDS}
    arrays.update(changes)
    np.savez(path, **{k: v for k, v in arrays.items() if v is not None})
    return path


def test_round_trip(tmp_path):
    dataset = synthetic_dataset(50, 3, 2)
    save_npz(dataset, tmp_path / "d.npz")
    loaded = load_npz(tmp_path / "d.npz")
    for field in DATASET_FIELDS:
        np.testing.assert_array_equal(getattr(loaded, field), getattr(dataset, field))
    assert list(tmp_path.iterdir()) == [tmp_path / "d.npz"]  # no temporary file left behind


@pytest.mark.parametrize(
    "changes, field, message",
    [
        ({"rewards": None}, "rewards", "missing field"),
        ({"actions": np.zeros((19, 1), np.float32)}, "actions", "has 19 rows"),
        ({"observations": np.zeros(20, np.float32)}, "observations", "expected 2 dimension"),
        ({"terminals": np.full(20, np.nan, np.float32)}, "terminals", "NaN or Inf"),
        ({"next_observations": np.full((20, 3), np.inf, np.float32)}, "next_observations", "NaN or Inf"),
        ({"next_observations": np.zeros((20, 4), np.float32)}, "next_observations", "has width 4"),
    ],
)
def test_bad_dataset_names_the_file_and_field(tmp_path, changes, field, message):
    path = write(tmp_path / "client.npz", **changes)
    with pytest.raises(DatasetError) as error:
        load_npz(path)
    assert str(path) in str(error.value) and f"'{field}'" in str(error.value) and message in str(error.value)


def test_corrupt_and_missing_files(tmp_path):
    broken = tmp_path / "broken.npz"
    broken.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(DatasetError, match="broken.npz: not a readable .npz dataset"):
        load_npz(broken)
    with pytest.raises(DatasetError, match="absent.npz: no such dataset file"):
        load_npz(tmp_path / "absent.npz")


def test_width_mismatch_with_the_federated_model(tmp_path):
    dataset = synthetic_dataset(10, 3, 1)
    with pytest.raises(
        DatasetError, match=r"site.npz: field 'observations' has width 3, the federated model expects 11"
    ):
        check_matches_model(dataset, 11, 1, "site.npz")
    with pytest.raises(DatasetError, match=r"field 'actions' has width 1, the federated model expects 3"):
        check_matches_model(dataset, 3, 3, "site.npz")
