"""The study registry: one record per model, and a new model runs through the whole study from its record
alone."""

from __future__ import annotations

import json
import pytest
import torch

from torchik.models import RBFN
from torchik.study import config, registry, runner
from torchik.study.cells import cell_seeds
from torchik.study.grids import FitPoint


def test_records_build_their_class_and_reject_unknown_names():
    for name, spec in registry.REGISTRY.items():
        assert spec.name == name
        point = spec.grid(2, True)[0]
        assert isinstance(spec.build(point.kwargs, 3), spec.cls)
    with pytest.raises(ValueError, match="unknown model 'MLP'"):
        registry.get("MLP")


def test_weight_cutoff_variant_follows_the_rule():
    class Weights:
        cutoff = 0.0

        def mean_weight(self, x):
            return torch.tensor(0.3)

    m = Weights()
    # w_cut = mean(W) + 0.1 K, clamped into [0, 1).
    assert registry.set_weight_cutoff(m, {"K": 2}, torch.zeros(1, 2)) == {"K": 2, "w_cut": pytest.approx(0.5),
                                                                          "mean_W": pytest.approx(0.3)}
    assert m.cutoff == pytest.approx(0.5)
    registry.set_weight_cutoff(m, {"K": -5}, torch.zeros(1, 2))
    assert m.cutoff == 0.0
    registry.set_weight_cutoff(m, {"K": 9}, torch.zeros(1, 2))
    assert 0.99 < m.cutoff < 1.0


def test_a_new_model_needs_only_its_registry_record(tmp_path, monkeypatch):
    spec = registry.ModelSpec(name="RBFN_SMALL", cls=RBFN, seed_family="SMALL",
                              grid=lambda m, quick: registry.REGISTRY["RBFN"].grid(m, True)[:2])
    monkeypatch.setitem(registry.REGISTRY, spec.name, spec)
    cfg = config.StudyConfig(robot="planar2r", models=(spec.name, "LWR"), runs=2, quick=True, seed=1, out=tmp_path,
                             progress=False, tensorboard=False, figures=False)
    result = runner.run_study(cfg)
    saved = json.loads((tmp_path / "planar2r" / "results.json").read_text())
    assert set(saved["models"]) == {"RBFN_SMALL", "LWR"} and saved["models"]["RBFN_SMALL"]["test_ms"] > 0
    assert "| RBFN_SMALL |" in (tmp_path / "planar2r" / "report.md").read_text()
    sel = result.selections["RBFN_SMALL"]
    # Its runs draw from its own seed family, not the study RBFN's centres.
    assert sel.seed == config.derive_seed(1, "SMALL", sel.point.key, sel.i_star)
    assert cell_seeds("RBFN_SMALL", "Q004", 1, 2) != cell_seeds("RBFN", "Q004", 1, 2)


@pytest.mark.parametrize("name", ["../x", "a/b", "", ".hidden", "x" * 65])
def test_names_that_could_be_paths_are_refused(name):
    with pytest.raises(ValueError, match="file-name-safe"):
        registry.ModelSpec(name=name, cls=RBFN, grid=lambda m, quick: [])
    with pytest.raises(ValueError, match="file-name-safe"):
        FitPoint(key=name)
