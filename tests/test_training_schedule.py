"""Adam + warmup/cosine: hand-computed values and torch's own schedulers as the oracle."""
from __future__ import annotations

import math

import pytest
import torch

from dispose.configio import config_from_dict, config_to_dict, load_config, save_config
from dispose.errors import DisposeInputError
from dispose.training.schedule import OptimConfig, lr_factor, make_optimizer, make_scheduler


def _rates(cfg: OptimConfig, max_steps: int) -> list[float]:
    """Learning rate used by every step 0..max_steps-1 of a LambdaLR run."""
    opt = make_optimizer([torch.nn.Parameter(torch.zeros(2))], cfg)
    sched = make_scheduler(opt, cfg, max_steps)
    rates = []
    for _ in range(max_steps):
        rates.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    return rates


def test_release_defaults():
    cfg = OptimConfig()
    assert (cfg.lr, cfg.betas, cfg.weight_decay, cfg.warmup_steps) == (3e-4, (0.9, 0.999), 0.0, 1000)
    assert (cfg.warmup_start_factor, cfg.eta_min, cfg.grad_clip_norm) == (1e-8, 1e-6, 1.1)
    assert OptimConfig.paper().lr == 4e-4
    assert OptimConfig.release_warmstart().warmup_steps == 500


def test_values_at_start_end_of_warmup_and_end():
    cfg, m = OptimConfig(), 3_000
    rates = _rates(cfg, m)
    assert rates[0] == pytest.approx(3e-4 * 1e-8, rel=1e-12)
    assert rates[500] == pytest.approx(3e-4 * (1e-8 + (1 - 1e-8) * 0.5), rel=1e-12)
    assert rates[1000] == pytest.approx(3e-4, rel=1e-12)
    # release: T_max = max_steps starts after the warmup, so the last step is not fully annealed
    last = 1e-6 + (3e-4 - 1e-6) * 0.5 * (1 + math.cos(math.pi * (m - 1 - 1000) / m))
    assert rates[-1] == pytest.approx(last, rel=1e-12)
    assert rates[-1] > 2 * cfg.eta_min
    assert lr_factor(25_000, cfg, 25_000) * cfg.lr > cfg.eta_min  # the release's Panoptic run too


def test_after_warmup_span_anneals_to_eta_min():
    cfg = OptimConfig(cosine_span="after_warmup", warmup_steps=10)
    assert lr_factor(100, cfg, 100) * cfg.lr == pytest.approx(1e-6, rel=1e-12)
    assert lr_factor(10, cfg, 100) == pytest.approx(1.0)
    rates = _rates(cfg, 100)
    assert all(a >= b for a, b in zip(rates[10:], rates[11:]))  # monotone cosine


def test_matches_torch_sequential_lr():
    """Oracle: the release's SequentialLR(LinearLR, CosineAnnealingLR) built from torch's own classes."""
    cfg, m = OptimConfig(warmup_steps=10), 60
    p = torch.nn.Parameter(torch.zeros(1))
    opt = torch.optim.Adam([p], lr=cfg.lr)
    ref = torch.optim.lr_scheduler.SequentialLR(opt, [
        torch.optim.lr_scheduler.LinearLR(opt, start_factor=cfg.warmup_start_factor, total_iters=cfg.warmup_steps),
        torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=m, eta_min=cfg.eta_min)], milestones=[cfg.warmup_steps])
    expected = []
    for _ in range(m):
        expected.append(opt.param_groups[0]["lr"])
        opt.step()
        ref.step()
    assert _rates(cfg, m) == pytest.approx(expected, rel=1e-9, abs=1e-15)


def test_no_warmup():
    cfg = OptimConfig(warmup_steps=0)
    assert lr_factor(0, cfg, 10) == 1.0


def test_optimizer_skips_frozen_parameters_and_uses_settings():
    net = torch.nn.Sequential(torch.nn.Linear(2, 3), torch.nn.Linear(3, 1))
    net[0].requires_grad_(False)
    opt = make_optimizer(net.parameters(), OptimConfig(lr=1e-3, betas=(0.8, 0.99), weight_decay=0.1))
    params = [p for g in opt.param_groups for p in g["params"]]
    assert len(params) == 2 and all(p.requires_grad for p in params)
    g = opt.param_groups[0]
    assert (g["lr"], g["betas"], g["weight_decay"]) == (1e-3, (0.8, 0.99), 0.1)
    groups = make_optimizer([{"params": list(net[1].parameters()), "lr": 5e-4}], OptimConfig())
    assert groups.param_groups[0]["lr"] == 5e-4
    net.requires_grad_(False)
    with pytest.raises(DisposeInputError, match="no trainable"):
        make_optimizer(net.parameters(), OptimConfig())


@pytest.mark.parametrize("kwargs, field", [({"cosine_span": "x"}, "cosine_span"), ({"lr": 0.0}, "lr"),
                                           ({"eta_min": 1.0}, "eta_min"), ({"grad_clip_norm": -1.0}, "grad_clip"),
                                           ({"warmup_start_factor": 0.0}, "warmup_start"),
                                           ({"betas": (0.9, 1.0)}, "betas")])
def test_bad_settings_name_the_field(kwargs, field):
    with pytest.raises(DisposeInputError, match=field):
        OptimConfig(**kwargs)


def test_scheduler_needs_steps():
    opt = make_optimizer([torch.nn.Parameter(torch.zeros(1))], OptimConfig())
    with pytest.raises(DisposeInputError, match="max_steps"):
        make_scheduler(opt, OptimConfig(), 0)


def test_config_yaml_round_trip(tmp_path):
    cfg = OptimConfig(lr=1e-3, betas=(0.5, 0.9))
    assert config_from_dict(OptimConfig, config_to_dict(cfg)) == cfg
    save_config(cfg, tmp_path / "o.yaml")
    assert load_config(OptimConfig, tmp_path / "o.yaml") == cfg
