"""Model checkpoints: exact round trips for both kinds, and clear refusals of other files."""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dynamics.emdn import EMDN
from dynamics.gp import GP, Hyper, posterior
from train.io.checkpoint import MAGIC, load_model, read_header, save_model


@pytest.fixture(scope="module")
def emdn():
    model = EMDN(3, 1, members=2, components=2, hidden=(8,), angle_dims=(2,), prior_nodes=6)
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(0, 10, (50, 2)), rng.uniform(-3, 3, (50, 1))], 1).astype(np.float32)
    u = rng.uniform(0, 1, (50, 1)).astype(np.float32)
    xn = x + rng.normal(0, 0.3, x.shape).astype(np.float32)
    p = model.init(jax.random.PRNGKey(0))
    p = model.with_normalisation(p, x, u, xn)
    p = model.condition_prior(p, x, jax.random.PRNGKey(1))
    return model, p, x, u


@pytest.fixture(scope="module")
def gp():
    rng = np.random.default_rng(1)
    z = rng.normal(size=(30, 5)).astype(np.float32)
    y = rng.normal(size=(30, 3)).astype(np.float32)
    model = GP(3, 1, (2,))
    state = model.attach(posterior(z, y, Hyper(np.full(5, 1.3), 0.8, 0.05)))
    return model, state


def test_emdn_round_trip_gives_identical_predictions(tmp_path, emdn):
    model, p, x, u = emdn
    path = save_model(tmp_path / "m.ckpt", model, p, meta={"note": "test"})
    model2, p2 = load_model(path, kind="emdn")
    assert model2 == model
    a, b = model.predict(p, x, u), model2.predict(p2, x, u)
    for f in ("mean", "var", "epistemic"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert read_header(path)["meta"] == {"note": "test"}
    assert [f for f in os.listdir(tmp_path) if f != "m.ckpt"] == []  # no temp file left behind


def test_emdn_with_the_push_encoding_round_trips(tmp_path, emdn):
    from sims.push import PushEncoding

    _, _, x, u = emdn
    model = EMDN(3, 1, members=2, hidden=(8,), prior_nodes=6, encoding=PushEncoding((0.4, 0.2), heading=False))
    p = model.init(jax.random.PRNGKey(0))
    p = model.with_normalisation(p, x, u, x + 0.1)
    path = save_model(tmp_path / "p.ckpt", model, p)
    assert read_header(path)["config"]["encoding"] == {"name": "push", "config": {"box_size": [0.4, 0.2], "heading": False}}
    model2, p2 = load_model(path, kind="emdn")
    assert model2 == model
    np.testing.assert_array_equal(model.predict(p, x, u).mean, model2.predict(p2, x, u).mean)


def test_gp_round_trip_gives_identical_predictions(tmp_path, gp):
    model, state = gp
    path = save_model(tmp_path / "g.ckpt", model, state)
    model2, state2 = load_model(path)
    assert model2 == model
    x = jnp.asarray([[1.0, 2.0, 0.5], [3.0, 4.0, -2.0]])
    u = jnp.asarray([[0.2], [0.9]])
    a, b = model.bind(state)(x, u), model2.bind(state2)(x, u)
    for f in ("mean", "var", "epistemic"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))


def test_wrong_kind_and_foreign_or_damaged_files_are_refused(tmp_path, emdn, gp):
    model, p, _, _ = emdn
    path = save_model(tmp_path / "m.ckpt", model, p)
    with pytest.raises(ValueError, match="holds a 'emdn' model, expected 'gp'"):
        load_model(path, kind="gp")
    gpath = save_model(tmp_path / "g.ckpt", *gp)
    with pytest.raises(ValueError, match="holds a 'gp' model, expected 'emdn'"):
        load_model(gpath, kind="emdn")

    foreign = tmp_path / "data.npz"
    np.savez(foreign, x=np.zeros(3))
    with pytest.raises(ValueError, match="not an fmplan model checkpoint"):
        load_model(foreign)

    data = path.read_bytes()
    damaged = tmp_path / "damaged.ckpt"
    damaged.write_bytes(data[:-5] + bytes(5))
    with pytest.raises(ValueError, match="damaged"):
        load_model(damaged)
    truncated = tmp_path / "truncated.ckpt"
    truncated.write_bytes(data[: len(MAGIC) + 4])
    with pytest.raises(ValueError, match="truncated"):
        load_model(truncated)
    with pytest.raises(FileNotFoundError):
        load_model(tmp_path / "missing.ckpt")
    with pytest.raises(ValueError, match="must be a dynamics.emdn.EMDN or dynamics.gp.GP"):
        save_model(tmp_path / "x.ckpt", object(), p)


def test_emdn_checkpoint_of_another_architecture_is_refused(tmp_path, emdn):
    model, p, _, _ = emdn
    path = save_model(tmp_path / "m.ckpt", model, p)
    # rewrite the header to claim wider layers: the stored arrays no longer fit
    import json
    import struct

    data = path.read_bytes()
    off = len(MAGIC)
    (n,) = struct.unpack("<Q", data[off : off + 8])
    header = json.loads(data[off + 8 : off + 8 + n])
    header["config"]["hidden"] = [16]
    head = json.dumps(header).encode()
    path.write_bytes(MAGIC + struct.pack("<Q", len(head)) + head + data[off + 8 + n :])
    with pytest.raises(ValueError, match="has shape"):
        load_model(path)


def _rewrite(path, out, edit_header=None, arrays=None):
    """A copy of checkpoint `path` at `out` with its header edited and/or its payload replaced, with a
    valid checksum (what a hand-edited or foreign-written file looks like)."""
    import hashlib
    import json
    import struct

    from flax import serialization

    data = path.read_bytes()
    off = len(MAGIC)
    (n,) = struct.unpack("<Q", data[off : off + 8])
    header = json.loads(data[off + 8 : off + 8 + n])
    body = data[off + 8 + n :] if arrays is None else serialization.msgpack_serialize(arrays)
    header.update(payload_bytes=len(body), payload_sha256=hashlib.sha256(body).hexdigest())
    if edit_header is not None:
        edit_header(header)
    head = json.dumps(header).encode()
    out.write_bytes(MAGIC + struct.pack("<Q", len(head)) + head + body)
    return out


def test_non_finite_parameters_are_refused_at_save_and_at_load_and_meta_nan_is_null(tmp_path, emdn, gp):
    from flax import serialization

    model, p, _, _ = emdn
    bad = {**p, "norm": {**p["norm"], "out_std": p["norm"]["out_std"].at[0].set(jnp.nan)}}
    with pytest.raises(ValueError, match="parameter norm/out_std holds NaN or inf"):
        save_model(tmp_path / "bad.ckpt", model, bad)
    assert not (tmp_path / "bad.ckpt").exists()
    gmodel, gstate = gp
    with pytest.raises(ValueError, match="parameter hyper/noise_var holds NaN or inf"):
        save_model(tmp_path / "badgp.ckpt", gmodel, gstate.replace(hyper=gstate.hyper._replace(noise_var=jnp.full(3, jnp.inf))))
    # a file with NaN parameters written by other means
    path = save_model(tmp_path / "m.ckpt", model, p, meta={"best_val_nll": float("nan"), "n": 3})
    arrays = jax.tree_util.tree_map(np.asarray, serialization.to_state_dict(bad))
    with pytest.raises(ValueError, match="parameter norm/out_std holds NaN or inf"):
        load_model(_rewrite(path, tmp_path / "nan.ckpt", arrays=arrays))
    # the header is strict JSON: NaN in meta is null
    head = read_header(path)
    assert head["meta"] == {"best_val_nll": None, "n": 3}
    assert b"NaN" not in path.read_bytes()[: 4096]


@pytest.mark.parametrize("which, edit, message", [
    ("emdn", lambda h: h["config"].update(foo=1), r"unknown key\(s\) \['foo'\] for EMDN"),
    ("emdn", lambda h: h["config"].update(members="2"), "config key 'members' must be an integer, got '2'"),
    ("emdn", lambda h: h["config"].update(hidden=8), "config key 'hidden' must be a list of integers"),
    ("emdn", lambda h: h["config"].update(prior_scale=True), "config key 'prior_scale' must be a number"),
    ("emdn", lambda h: h["config"].update(prior_dims="xy"), "config key 'prior_dims' must be a list of integers or null"),
    ("emdn", lambda h: h["config"].pop("state_dim"), r"lacks required key\(s\) \['state_dim'\] for EMDN"),
    ("emdn", lambda h: h["config"].update(members=3), r"config says members=3 but its parameters hold \[2\] member"),
    ("emdn", lambda h: h["config"].update(members=0), "E-MDN config is not valid: members must be >= 1"),
    ("emdn", lambda h: h.update(config=[1, 2]), "header's 'config' must be an object, got list"),
    ("emdn", lambda h: h.pop("config"), "header lacks 'config'"),
    ("emdn", lambda h: h.update(meta=5), "header's 'meta' must be an object, got int"),
    ("gp", lambda h: h["config"].pop("state_dim"), r"lacks required key\(s\) \['state_dim'\] for GP"),
    ("gp", lambda h: h["config"].update(state_dim="3"), "config key 'state_dim' must be an integer"),
    ("gp", lambda h: h["config"].update(angle_dims=[7]), "GP config is not valid"),
    ("gp", lambda h: h["config"].update(foo=1), r"unknown key\(s\) \['foo'\] for GP"),
    ("gp", lambda h: h["config"].update(state_dim=4), "GP state has inputs"),
])
def test_edited_headers_with_a_valid_checksum_are_refused_naming_the_key(tmp_path, emdn, gp, which, edit, message):
    model, params = (emdn[0], emdn[1]) if which == "emdn" else gp
    path = save_model(tmp_path / "m.ckpt", model, params)
    with pytest.raises(ValueError, match=message):
        load_model(_rewrite(path, tmp_path / "edited.ckpt", edit_header=edit))


def test_a_model_of_another_member_count_refuses_the_parameters(emdn):
    model, p, x, u = emdn
    other = EMDN(3, 1, members=3, components=2, hidden=(8,), angle_dims=(2,), prior_nodes=6)
    with pytest.raises(ValueError, match=r"params hold \[2\] member\(s\) but the model has members=3"):
        other.predict(p, x[:2], u[:2])


def test_a_checkpoint_from_before_the_new_emdn_fields_loads_with_their_old_values(tmp_path, emdn):
    """A header written before "activation", "residual" and "prior_centred" existed rebuilds the model those files
    held (`dynamics.emdn.LEGACY`'s values: tanh, no residual, uncentred prior), with identical predictions."""
    import json
    import struct

    from dynamics.emdn import LEGACY

    _, _, x, u = emdn
    model = EMDN(3, 1, members=2, hidden=(8,), angle_dims=(2,), prior_dims=(0, 1), prior_nodes=6, **LEGACY)
    p = model.with_normalisation(model.init(jax.random.PRNGKey(0)), x, u, x + 0.1)
    path = save_model(tmp_path / "old.ckpt", model, p)
    data = path.read_bytes()
    (n,) = struct.unpack("<Q", data[len(MAGIC):len(MAGIC) + 8])
    header = json.loads(data[len(MAGIC) + 8:len(MAGIC) + 8 + n])
    for key in ("activation", "residual", "prior_centred"):
        del header["config"][key]
    del header["content_sha256"]  # nor the content hash, which came later still
    head = json.dumps(header).encode()
    path.write_bytes(MAGIC + struct.pack("<Q", len(head)) + head + data[len(MAGIC) + 8 + n:])
    old, p2 = load_model(path, kind="emdn")
    assert old == model
    np.testing.assert_array_equal(old.predict(p2, x, u).mean, model.predict(p, x, u).mean)


# ------------------------------------------------------------------------------------------------ issue 30 (5)
def _header_and_body(path):
    import json
    import struct

    data = path.read_bytes()
    (n,) = struct.unpack("<Q", data[len(MAGIC):len(MAGIC) + 8])
    return json.loads(data[len(MAGIC) + 8:len(MAGIC) + 8 + n]), data[len(MAGIC) + 8 + n:]


@pytest.mark.parametrize("edit", [
    lambda h: h["config"].update(prior_scale=h["config"]["prior_scale"] + 1.0),  # a prior setting
    lambda h: h["config"]["encoding"]["config"].update(box_size=[0.8, 0.4]),  # an encoding field
    lambda h: h["meta"].update(note="edited"),
])
def test_a_header_edited_by_hand_is_refused_by_its_content_hash(tmp_path, emdn, edit):
    """Issue 30 (5): a checkpoint whose header was edited (the payload's own checksum still valid) loaded without
    a word and predicted other values; the content hash over header and parameters refuses it."""
    from sims.push import PushEncoding

    _, _, x, u = emdn
    model = EMDN(3, 1, members=2, hidden=(8,), prior_nodes=6, encoding=PushEncoding((0.4, 0.2), heading=False))
    p = model.with_normalisation(model.init(jax.random.PRNGKey(0)), x, u, x + 0.1)
    path = save_model(tmp_path / "m.ckpt", model, p)
    header = read_header(path)
    assert len(header["content_sha256"]) == 64
    edited = _rewrite(path, tmp_path / "m2.ckpt", edit_header=edit)
    with pytest.raises(ValueError, match=r"m2.ckpt was changed after fmplan wrote it \(content hash mismatch\)"):
        load_model(edited)
    with pytest.raises(ValueError, match="content hash mismatch"):
        read_header(edited)
    from train.io.data import written_by_fmplan

    assert written_by_fmplan(path) and not written_by_fmplan(edited)  # edited: the user's now (--force replaces it)


def test_edited_parameters_are_refused_and_a_checkpoint_without_a_hash_loads_with_a_warning(tmp_path, emdn, caplog):
    import logging

    from flax import serialization

    model, p, x, u = emdn
    path = save_model(tmp_path / "m.ckpt", model, p)
    arrays = jax.tree_util.tree_map(np.asarray, serialization.to_state_dict(p))
    arrays["norm"]["out_mean"] = arrays["norm"]["out_mean"] + 1.0  # payload rewritten with a valid payload checksum
    with pytest.raises(ValueError, match="content hash mismatch"):
        load_model(_rewrite(path, tmp_path / "p.ckpt", arrays=arrays))
    old = _rewrite(path, tmp_path / "old.ckpt", edit_header=lambda h: h.pop("content_sha256"))  # before the hash
    with caplog.at_level(logging.WARNING, logger="train.io.data"):
        model2, p2 = load_model(old)
    assert any("written before fmplan kept content hashes" in r.getMessage() for r in caplog.records)
    np.testing.assert_array_equal(model2.predict(p2, x, u).mean, model.predict(p, x, u).mean)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="train.io.data"):
        load_model(path)  # a checked file: no warning
    assert not caplog.records


def test_the_content_hash_covers_names_dtypes_shapes_and_bytes():
    from train.io.data import content_hash

    h = {"format": "fmplan.x", "version": 1}
    base = content_hash(h, {"a": np.zeros(4, np.float32)})
    assert content_hash({**h, "content_sha256": "ignored"}, {"a": np.zeros(4, np.float32)}) == base
    others = [content_hash(h, {"b": np.zeros(4, np.float32)}), content_hash(h, {"a": np.zeros(4, np.float64)}),
              content_hash(h, {"a": np.zeros((2, 2), np.float32)}), content_hash(h, {"a": np.ones(4, np.float32)}),
              content_hash({**h, "version": 2}, {"a": np.zeros(4, np.float32)}),
              content_hash(h, {"a": np.zeros(4, np.float32), "b": np.zeros(0)})]
    assert base not in others and len(set(others)) == len(others)
    assert content_hash(h, {"a": np.zeros(4, ">f4")}) == base  # byte order is not content
