"""Dataset files: round trip, atomic writes, refusal of foreign and broken files, and `fmplan collect`."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

from sims.push import Dataset
from train.cli import main
from train.io.data import load_dataset, save_dataset


def _dataset(n=7):
    rng = np.random.default_rng(0)
    return Dataset(
        jnp.asarray(rng.uniform(0, 10, (n, 3)), jnp.float32),
        jnp.asarray(rng.uniform(0, 1, (n, 1)), jnp.float32),
        jnp.asarray(rng.uniform(0, 10, (n, 3)), jnp.float32),
    )


def test_round_trip_keeps_arrays_and_meta(tmp_path):
    ds = _dataset()
    meta = {"seed": 3, "lesions": [{"circle": [5, 5, 1.5]}]}
    path = save_dataset(tmp_path / "d.npz", ds, meta)
    back, meta_back = load_dataset(path)
    for a, b in zip(ds, back):
        np.testing.assert_array_equal(a, b)
        assert b.dtype == jnp.float32
    assert meta_back == meta
    assert [p.name for p in tmp_path.iterdir()] == ["d.npz"]  # no temp file left behind


def test_reading_a_dataset_needs_no_mujoco(tmp_path):
    """A 4-D system's data round-trips through train.io.data in a fresh interpreter that never imports mujoco."""
    import subprocess
    import sys

    from dynamics.data import Dataset as Home

    assert Dataset is Home  # sims.push.Dataset is an alias
    rng = np.random.default_rng(1)
    ds = Home(*(rng.normal(size=s).astype(np.float32) for s in ((5, 4), (5, 2), (5, 4))))
    path = save_dataset(tmp_path / "d4.npz", ds, {"system": "4-D"})
    code = (
        "import sys, train.io.data\n"
        f"ds, meta = train.io.data.load_dataset({str(path)!r})\n"
        "assert ds.x.shape == (5, 4) and ds.u.shape == (5, 2) and meta == {'system': '4-D'}\n"
        "train.io.data.save_dataset(sys.argv[1], ds)\n"
        "assert 'mujoco' not in sys.modules, sorted(m for m in sys.modules if 'mujoco' in m)\n"
    )
    subprocess.run([sys.executable, "-c", code, str(tmp_path / "again.npz")], check=True, timeout=120)
    np.testing.assert_array_equal(load_dataset(tmp_path / "again.npz")[0].u, ds.u)


def test_truncated_file_is_refused(tmp_path):
    path = save_dataset(tmp_path / "d.npz", _dataset())
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="truncated or not an .npz"):
        load_dataset(path)


def test_foreign_npz_is_refused(tmp_path):
    np.savez(tmp_path / "other.npz", x=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="no header"):
        load_dataset(tmp_path / "other.npz")
    header = np.frombuffer(json.dumps({"format": "someone-else", "version": 1}).encode(), np.uint8)
    np.savez(tmp_path / "foreign.npz", header=header, x=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="not a fmplan.push-dataset file"):
        load_dataset(tmp_path / "foreign.npz")


def test_pickled_object_array_is_refused(tmp_path):
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(ValueError):
        load_dataset(tmp_path / "obj.npy")


def test_missing_file_and_bad_arrays(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_dataset(tmp_path / "nope.npz")
    bad = _dataset()._replace(x=jnp.full((7, 3), jnp.nan))
    with pytest.raises(ValueError, match="NaN"):
        save_dataset(tmp_path / "bad.npz", bad)
    assert not (tmp_path / "bad.npz").exists()


def test_fmplan_collect_writes_dataset_and_plot(tmp_path):
    out, png = tmp_path / "data.npz", tmp_path / "data.png"
    rc = main(["collect", "--n", "8", "--lesion", "circle:5,5,1.5", "--seed", "1", "--out", str(out), "--plot", str(png)])
    assert rc == 0
    ds, meta = load_dataset(out)
    assert ds.x.shape == (8, 3)
    assert meta["seed"] == 1 and meta["lesions"] == [{"circle": [5.0, 5.0, 1.5]}]
    assert np.all(np.hypot(ds.x[:, 0] - 5, ds.x[:, 1] - 5) > 1.5)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_fmplan_collect_rejects_bad_lesion(tmp_path, capsys):
    rc = main(["collect", "--n", "8", "--lesion", "circle:5,5", "--out", str(tmp_path / "d.npz")])
    assert rc == 2
    assert "expected circle:cx,cy,r" in capsys.readouterr().err
    assert not (tmp_path / "d.npz").exists()


# ------------------------------------------------------------------------------------------------ issue 30 (5)
def _rewrite_npz(path, out, edit_header=None, edit_arrays=None):
    """A copy of an fmplan .npz with its header and/or arrays edited (what a hand-edited file looks like)."""
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    header = json.loads(arrays.pop("header").tobytes())
    if edit_header is not None:
        edit_header(header)
    if edit_arrays is not None:
        edit_arrays(arrays)
    np.savez(out, header=np.frombuffer(json.dumps(header).encode(), np.uint8), **arrays)
    return out


@pytest.mark.parametrize("edit_header, edit_arrays", [
    (lambda h: h["meta"].update(seed=4), None),
    (lambda h: h["meta"]["lesions"].clear(), None),
    (None, lambda a: a.update(u=a["u"] * 2)),
    (None, lambda a: a.update(x=a["x"].astype(np.float64))),
    (None, lambda a: a.update(extra=np.zeros(3))),
])
def test_an_edited_dataset_is_refused_by_its_content_hash(tmp_path, edit_header, edit_arrays):
    path = save_dataset(tmp_path / "d.npz", _dataset(), {"seed": 3, "lesions": [{"circle": [5, 5, 1.5]}]})
    with np.load(path) as npz:
        assert len(json.loads(npz["header"].tobytes())["content_sha256"]) == 64
    edited = _rewrite_npz(path, tmp_path / "e.npz", edit_header, edit_arrays)
    with pytest.raises(ValueError, match=r"e.npz was changed after fmplan wrote it \(content hash mismatch\)"):
        load_dataset(edited)


def test_an_edited_episode_is_refused_and_files_from_before_the_hash_load(tmp_path, caplog):
    import logging

    from train.viz import render

    ep = render.Episode("push", np.zeros((3, 3), np.float32), {"label": "a"}, {"goal": np.array([1.0, 2.0])})
    path = render.save_episode(tmp_path / "a.episode.npz", ep)
    edited = _rewrite_npz(path, tmp_path / "b.episode.npz", lambda h: h["meta"].update(label="b"))
    with pytest.raises(ValueError, match="content hash mismatch"):
        render.load_episode(edited)
    old = _rewrite_npz(path, tmp_path / "old.episode.npz", lambda h: h.pop("content_sha256"))
    with caplog.at_level(logging.WARNING, logger="train.io.data"):
        assert render.load_episode(old).meta == {"label": "a"}
    assert any("written before fmplan kept content hashes" in r.getMessage() for r in caplog.records)
    ds_old = _rewrite_npz(save_dataset(tmp_path / "d.npz", _dataset(), {"seed": 1}), tmp_path / "dold.npz",
                          lambda h: h.pop("content_sha256"))
    assert load_dataset(ds_old)[1] == {"seed": 1}


def test_dataset_headers_are_strict_json_and_object_arrays_are_never_written(tmp_path):
    from train.io.data import npz_bytes

    path = save_dataset(tmp_path / "d.npz", _dataset(), {"loss": float("nan"), "t": (1, 2)})
    assert load_dataset(path)[1] == {"loss": None, "t": [1, 2]}
    with pytest.raises(ValueError, match="Python objects"):
        npz_bytes({"a": np.array([{"x": 1}], dtype=object)}, {"format": "fmplan.x", "version": 1})
