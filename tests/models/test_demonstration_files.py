"""Demonstrations files read without trusting them: the .npz archive (known members only, each
checked before it is decompressed), the .csv text (plain ASCII integers, real line numbers and
columns), regular files only, and tensors that require grad."""

from __future__ import annotations

import io
import os
import struct
import warnings
import zipfile

import numpy as np
import pytest
import torch

from models import Demonstrations, ExactObservation, GaussianObservation, GridWorld, NeighborNoise
from pgm.errors import ModelError


def _npy(array: np.ndarray) -> bytes:
    out = io.BytesIO()
    np.lib.format.write_array(out, array, allow_pickle=True)
    return out.getvalue()


def _zip(path, members: dict[str, bytes], compression=zipfile.ZIP_DEFLATED) -> None:
    with zipfile.ZipFile(path, "w", compression) as zf:
        for name, blob in members.items():
            zf.writestr(name, blob)


GOOD = {"observations.npy": _npy(np.array([0, 1, 2])), "lengths.npy": _npy(np.array([3]))}


# ----------------------------------------------------------------------------- .npz
def test_unknown_members_are_never_decompressed(tmp_path):
    """Regression: every member was decompressed eagerly, even an unused one."""
    path = tmp_path / "d.npz"
    _zip(path, {**GOOD, "extra.npy": _npy(np.zeros(1000)), "notes.txt": b"hello"})
    blob = bytearray(path.read_bytes())
    start = blob.index(b"extra.npy") + len(b"extra.npy")  # the local entry's data follow
    blob[start:start + 64] = b"\xff" * 64  # a corrupt deflate stream: fatal if read
    path.write_bytes(bytes(blob))
    assert Demonstrations.load(path).observations[0].tolist() == [0, 1, 2]


def test_a_declared_size_beyond_the_cap_is_refused_before_decompressing(tmp_path, monkeypatch):
    """Regression: a small file expanding to gigabytes was decompressed (a zip bomb)."""
    path = tmp_path / "bomb.npz"
    _zip(path, {**GOOD, "states.npy": _npy(np.zeros(2**18, dtype=np.int64))})  # 2 MiB of zeros
    assert path.stat().st_size < 10_000
    from models.demonstrations import npzfile

    monkeypatch.setattr(npzfile, "MAX_NPZ_BYTES", 2**20)

    def never(*args, **kwargs):
        raise AssertionError("decompressed")

    monkeypatch.setattr(np.lib.format, "read_array", never)
    with pytest.raises(ModelError, match="MAX_NPZ_BYTES"):
        Demonstrations.load(path)


def _patch_size(blob: bytes, name: bytes, size: int) -> bytes:
    """The archive with the uncompressed size of member ``name`` set to ``size`` in its
    central directory entry."""
    b = bytearray(blob)
    entry = b.index(b"PK\x01\x02")
    while b[entry + 46: entry + 46 + len(name)] != name:
        entry = b.index(b"PK\x01\x02", entry + 4)
    b[entry + 24: entry + 28] = struct.pack("<I", size)
    return bytes(b)


def test_a_shape_that_disagrees_with_the_archive_is_refused(tmp_path):
    header = _npy(np.zeros(10**6, dtype=np.int64))[:128]  # claims 8 MB; holds 16 bytes
    path = tmp_path / "d.npz"
    _zip(path, {**GOOD, "states.npy": header + b"\0" * 16})
    with pytest.raises(ModelError, match=r"declares shape \(1000000,\)"):
        Demonstrations.load(path)
    path.write_bytes(_patch_size(path.read_bytes(), b"states.npy", 128 + 8 * 10**6))
    with pytest.raises(ModelError, match="more than compression can give"):
        Demonstrations.load(path)


def test_a_bare_npy_and_members_that_are_not_npy(tmp_path):
    bare = tmp_path / "bare.npz"
    np.save(tmp_path / "bare.npy", np.arange(3))
    os.replace(tmp_path / "bare.npy", bare)  # Regression: TypeError traceback
    with pytest.raises(ModelError, match="single .npy array"):
        Demonstrations.load(bare)
    text = tmp_path / "text.npz"  # Regression: AttributeError
    _zip(text, {"observations.npy": b"0,1,2", "lengths.npy": b"3"})
    with pytest.raises(ModelError, match="'observations' member is not a readable .npy"):
        Demonstrations.load(text)


def test_an_object_array_is_named_as_a_pickle(tmp_path):
    path = tmp_path / "d.npz"
    _zip(path, {**GOOD, "actions.npy": _npy(np.array([None, 1, 2], dtype=object))})
    with pytest.raises(ModelError, match="holds a pickled object array; not loaded"):
        Demonstrations.load(path)


def test_unsigned_values_beyond_int64_are_refused(tmp_path):
    """Regression: uint64 2**64 - 1 wrapped to -1, a missing observation (log-likelihood 0)."""
    path = tmp_path / "d.npz"
    np.savez(path, observations=np.array([0, 2**64 - 1], dtype=np.uint64), lengths=[2])
    with pytest.raises(ModelError, match="beyond the int64 range"):
        Demonstrations.load(path)
    with pytest.raises(ModelError, match="beyond the int64 range"):
        Demonstrations([np.array([0, 2**64 - 1], dtype=np.uint64)])
    assert Demonstrations([np.array([0, 2**63 - 1], dtype=np.uint64)]).observations[0][1] == \
        2**63 - 1


def test_true_actions_and_states_out_of_range_are_named(tmp_path):
    demos = Demonstrations([[0, 1, 2]], states=[[0, 1, 7]], actions=[[0, 9, 1]])
    with pytest.raises(ModelError, match="trajectory 0, step 1: true action 9"):
        demos.check_truth(8, 4)
    with pytest.raises(ModelError, match="trajectory 0, step 2: true state 7"):
        demos.check_truth(4, 10)
    demos.check_truth(8, 10)


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_a_file_of_missing_observations_warns(tmp_path, suffix):
    path = tmp_path / f"d{suffix}"
    Demonstrations([[-1, -1], [-1]]).save(path)
    with pytest.warns(UserWarning, match="every observation is missing"):
        Demonstrations.load(path)
    Demonstrations([[-1, 0]]).save(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Demonstrations.load(path)


# ----------------------------------------------------------------------------- regular files
@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_devices_and_fifos_are_not_read(tmp_path, suffix):
    """Regression: a symlink to /dev/urandom was read until 6 GB."""
    link = tmp_path / f"random{suffix}"
    link.symlink_to("/dev/urandom")
    with pytest.raises(ModelError, match="character device"):
        Demonstrations.load(link)
    fifo = tmp_path / f"pipe{suffix}"
    os.mkfifo(fifo)
    with pytest.raises(ModelError, match="FIFO"):
        Demonstrations.load(fifo)


def test_the_csv_size_is_capped(tmp_path, monkeypatch):
    from models.demonstrations import csvfile

    path = tmp_path / "d.csv"
    path.write_text("trajectory,time,observation\n" + "0,0,1\n")
    monkeypatch.setattr(csvfile, "MAX_CSV_BYTES", 20)
    with pytest.raises(ModelError, match="larger than"):
        Demonstrations.load(path)


# ----------------------------------------------------------------------------- .csv
@pytest.mark.parametrize("cell, column", [
    ("1_0", "column 3 (observation)"), ("\u0661\u0662", "column 3 (observation)"),
    ("\uff11", "column 3 (observation)"),
])
def test_only_plain_ascii_integers(tmp_path, cell, column):
    """Regression: int() read '1_0' as 10 and Arabic-Indic digits as 12, silently."""
    path = tmp_path / "d.csv"
    path.write_text(f"trajectory,time,observation\n0,0,{cell}\n", encoding="utf-8")
    with pytest.raises(ModelError, match=f"line 2, {column.replace('(', '.').replace(')', '.')}"):
        Demonstrations.load(path)


@pytest.mark.parametrize("row", ["0_0,0,1,0", "0,\u0660,1,0", "0,0,1,2_0"])
def test_integer_columns_refuse_underscores_and_other_digits(tmp_path, row):
    path = tmp_path / "d.csv"
    path.write_text(f"trajectory,time,observation,state\n{row}\n", encoding="utf-8")
    with pytest.raises(ModelError, match="line 2, column .* is not a plain integer"):
        Demonstrations.load(path)


def test_line_numbers_count_the_metadata_and_blank_lines(tmp_path):
    """Regression: errors were one line off after '# pgm' and blank lines were not counted."""
    path = tmp_path / "d.csv"
    path.write_text('# pgm {"a": 1}\ntrajectory,time,observation\n0,0,1\n\n\n0,1,x\n')
    with pytest.raises(ModelError, match=r"line 6, column 3 \(observation\)"):
        Demonstrations.load(path)
    path.write_text('trajectory,time,observation\n\n0,0,"1\n2"\n0,1,x\n')  # a quoted newline
    with pytest.raises(ModelError, match="line 3"):
        Demonstrations.load(path)


@pytest.mark.parametrize("header, needle", [
    ("trajectory,time,observation,observation", "'observation' appears twice"),
    ("trajectory,time,y0,y0", "'y0' appears twice"),
    ("trajectory,time,observation,y0", "one kind"),
    ("trajectory,time,y1", "y0..y0"),
])
def test_duplicate_or_mixed_observation_columns_are_refused(tmp_path, header, needle):
    path = tmp_path / "d.csv"
    path.write_text(f"{header}\n" + "0,0," + ",".join(["1"] * (header.count(",") - 1)) + "\n")
    with pytest.raises(ModelError, match=needle):
        Demonstrations.load(path)


def test_spreadsheet_style_cells_still_load(tmp_path):
    path = tmp_path / "d.csv"
    path.write_text("trajectory,time,observation,state\n0,0, 3.0 ,1\n0,1,,+2\n0,2,NaN,0\n")
    demos = Demonstrations.load(path)
    assert demos.observations[0].tolist() == [3, -1, -1]
    assert demos.states[0].tolist() == [1, 2, 0]


# ----------------------------------------------------------------------------- API types
def test_tensors_that_require_grad_are_detached():
    """Regression: RuntimeError "Can't call numpy() on Tensor that requires grad"."""
    y = torch.tensor([[0.5, 1.0], [2.0, 3.0]], requires_grad=True)
    demos = Demonstrations([y])
    assert not demos.observations[0].requires_grad
    assert demos.observations[0].tolist() == [[0.5, 1.0], [2.0, 3.0]]
    with pytest.raises(ModelError, match="dense"):
        Demonstrations([torch.tensor([0, 1]).to_sparse()])
    with pytest.raises(ModelError, match="dense"):
        Demonstrations([torch.empty(3, device="meta")])


@pytest.mark.parametrize("make", [
    lambda: NeighborNoise(None, 0.8), lambda: ExactObservation("grid"),
    lambda: GaussianObservation(np.zeros((3, 2)), 0.5),
], ids=["neighbor", "exact", "gaussian"])
def test_observation_models_need_an_environment(make):
    """Regression: NeighborNoise(None, .8) raised AttributeError."""
    with pytest.raises(ModelError, match="needs an Environment"):
        make()
    assert NeighborNoise(GridWorld(2, 2), 0.8).n_states == 4
