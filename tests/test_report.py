"""Uncertainty maps and heat maps, position_uncertainty, and the `fmplan train` / `fmplan heatmap` commands."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from dynamics.protocol import Prediction
from dynamics.uncertainty import default_actions, default_headings, position_uncertainty
from train.viz.report import lesion_contrast, plot_uncertainty_map, uncertainty_map


def analytic_model(x, u):
    """var_d = (1 + x)² · (d + 1) · (1 + u), epistemic = y² per entry: known scores at every pose."""
    lead = jnp.broadcast_shapes(x.shape[:-1], u.shape[:-1])
    x = jnp.broadcast_to(x, lead + (3,))
    u = jnp.broadcast_to(u, lead + (1,))
    var = (1.0 + x[..., :1]) ** 2 * jnp.arange(1.0, 4.0) * (1.0 + u)
    epi = jnp.broadcast_to(x[..., 1:2] ** 2, lead + (3,)) + 0.0 * x[..., 2:3]
    return Prediction(x, var, epi)


def test_position_uncertainty_is_the_mean_sigma_over_pushes():
    xy = jnp.asarray([[1.0, 2.0], [3.0, 0.5]])
    acts, heads = default_actions(4), default_headings(3)
    got = position_uncertainty(analytic_model, xy, acts, heads, kind="total", dims=None)  # all three entries
    want = [np.mean([np.sqrt(np.sum((1 + p[0]) ** 2 * np.arange(1, 4) * (1 + a))) for a in np.asarray(acts[:, 0])
                     for _ in range(3)]) for p in np.asarray(xy)]
    np.testing.assert_allclose(got, want, rtol=1e-5)
    epi = position_uncertainty(analytic_model, xy, acts, heads, kind="epistemic", dims=(0, 1))
    np.testing.assert_allclose(epi, np.sqrt(2.0) * np.asarray(xy[:, 1]), rtol=1e-5)
    with pytest.raises(ValueError, match="kind"):
        position_uncertainty(analytic_model, xy, kind="aleatoric")
    with pytest.raises(ValueError, match="xy must have shape"):
        position_uncertainty(analytic_model, jnp.zeros((3,)))


def test_one_sigma_of_a_position_for_the_map_the_heatmap_and_the_demo():
    """The map's default score is the σ of the position (x, y) in m, not θ mixed in (issue 31): with epistemic
    variance y² on every entry, √2·y; all three entries only when asked (√3·y)."""
    from dynamics.uncertainty import POSITION_DIMS

    umap = uncertainty_map(analytic_model, grid=(4, 3), table_size=(4.0, 3.0))
    np.testing.assert_allclose(umap.epistemic, np.sqrt(2.0) * np.broadcast_to(umap.ys[:, None], (3, 4)), rtol=1e-5)
    every = uncertainty_map(analytic_model, grid=(4, 3), table_size=(4.0, 3.0), dims=None)
    np.testing.assert_allclose(every.epistemic, np.sqrt(1.5) * umap.epistemic, rtol=1e-5)
    assert POSITION_DIMS == (0, 1)


def test_uncertainty_map_grid_and_lesion_contrast():
    umap = uncertainty_map(analytic_model, grid=(10, 5), table_size=(10.0, 5.0))
    assert umap.total.shape == umap.epistemic.shape == (5, 10)
    np.testing.assert_allclose(umap.xs, np.arange(10) + 0.5)
    np.testing.assert_allclose(umap.ys, np.arange(5) + 0.5)
    np.testing.assert_allclose(umap.epistemic, np.sqrt(2.0) * umap.ys[:, None] * np.ones((1, 10)), rtol=1e-5)
    from sims.push import Rect

    c = lesion_contrast(umap, [Rect((0.0, 3.0), (10.0, 5.0))], "epistemic")  # rows y = 3.5, 4.5
    inside = np.sqrt(2.0) * np.mean([3.5, 4.5])
    outside = np.sqrt(2.0) * np.mean([0.5, 1.5, 2.5])
    assert c["inside"] == pytest.approx(inside, rel=1e-5)
    assert c["ratio"] == pytest.approx(inside / outside, rel=1e-5)


def test_heat_map_png_with_data_and_lesions(tmp_path):
    from sims.push import Circle, Dataset

    umap = uncertainty_map(analytic_model, grid=(8, 8))
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 10, (30, 3)).astype(np.float32)
    ds = Dataset(x, np.zeros((30, 1), np.float32), x + 0.3)
    path = plot_uncertainty_map(umap, tmp_path / "map.png", "epistemic", data=ds, lesions=[Circle((5, 5), 1.5)])
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000


def test_cli_train_and_heatmap_end_to_end(tmp_path, capsys):
    from sims.push import Circle, Dataset
    from train.io.checkpoint import load_model
    from train.cli import main
    from train.io.data import save_dataset

    rng = np.random.default_rng(1)
    n = 80
    x = np.concatenate([rng.uniform(0, 10, (n, 2)), rng.uniform(-3, 3, (n, 1))], 1).astype(np.float32)
    u = rng.uniform(0, 1, (n, 1)).astype(np.float32)
    ds = Dataset(x, u, x + rng.normal(0, 0.2, x.shape).astype(np.float32))
    data = tmp_path / "data.npz"
    save_dataset(data, ds, {"lesions": [Circle((5.0, 5.0), 1.5).to_json()], "seed": 0})

    ck = tmp_path / "m.ckpt"
    assert main(["train", "--data", str(data), "--out", str(ck), "--members", "2", "--components", "1",
                 "--hidden", "8", "--epochs", "3", "--prior-nodes", "6", "--no-progress"]) == 0
    model, params = load_model(ck, kind="emdn")
    assert model.members == 2 and model.angle_dims == (2,) and model.encoding is None  # no world in the header
    pk = tmp_path / "p.ckpt"
    assert main(["train", "--data", str(data), "--out", str(pk), "--members", "2", "--components", "1", "--hidden", "8",
                 "--epochs", "2", "--prior-nodes", "6", "--encoding", "push", "--no-progress"]) == 0
    from sims.push import PushEncoding

    assert load_model(pk, kind="emdn")[0].encoding == PushEncoding()
    png = tmp_path / "map.png"
    assert main(["heatmap", "--model", str(ck), "--out", str(png), "--data", str(data), "--grid", "8"]) == 0
    out = capsys.readouterr().out
    assert "epistemic σ of the position (x, y), m inside/outside lesions" in out and png.read_bytes()[:4] == b"\x89PNG"

    gck = tmp_path / "g.ckpt"
    assert main(["train", "--model", "gp", "--data", str(data), "--out", str(gck), "--gp-steps", "5",
                 "--max-points", "40", "--no-progress"]) == 0
    assert main(["heatmap", "--model", str(gck), "--out", str(tmp_path / "g.png"), "--grid", "6",
                 "--kind", "epistemic"]) == 0
    assert main(["train", "--data", str(tmp_path / "missing.npz"), "--out", str(ck)]) == 2
    assert "no such file" in capsys.readouterr().err
