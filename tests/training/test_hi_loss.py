"""π_hi loss against a direct float64 computation, clamp and uniform term included."""

from __future__ import annotations

import numpy as np
import torch

from tests.training.train_fixtures import tiny_hi
from training.policies.hi.model import gaussian_nll, gmm_loss


def direct_loss(logits, means, target, mask, variances, floor, u_coef, clamp=True):
    """Straight from the formula, one sample and one component at a time, float64."""
    out = []
    for b in range(logits.shape[0]):
        idx = [i for i in range(logits.shape[1]) if mask[b, i]]
        z = [logits[b, i] for i in idx]
        m = max(z)
        lse = m + np.log(sum(np.exp(v - m) for v in z))
        total = 0.0
        for s2 in variances:
            terms, uterms = [], []
            for i in idx:
                d2 = sum(float(np.sum((means[b, i, k] - target[b, k]) ** 2)) for k in range(4))
                lw = logits[b, i] - lse
                lw = max(lw, floor) if clamp else lw
                terms.append(-0.5 * d2 / s2 + lw)
                uterms.append(-0.5 * d2 / s2 + max(np.log(1.0 / len(idx)), floor))
            for ts, coef in ((terms, 1.0), (uterms, u_coef)):
                mx = max(ts)
                total -= coef * (mx + np.log(sum(np.exp(t - mx) for t in ts)))
        out.append(total)
    return np.array(out)


def test_loss_matches_direct_float64() -> None:
    cfg = tiny_hi()
    rng = np.random.default_rng(0)
    B, T = 3, 7
    logits = rng.normal(0, 3, (B, T))
    logits[0, 2] = -40.0  # far below the others: its log-weight is clamped to -10
    logits[1, 4] = 25.0
    means = rng.normal(0, 0.3, (B, T, 4, 3))
    target = rng.normal(0, 0.3, (B, 4, 3))
    mask = rng.random((B, T)) > 0.25
    mask[:, 0] = True
    mask[0, 2] = True
    want = direct_loss(logits, means, target, mask, cfg.variances, cfg.log_weight_floor, cfg.uniform_weight)
    mean, per = gmm_loss(torch.tensor(logits), torch.tensor(means), torch.tensor(target), torch.tensor(mask), cfg)
    np.testing.assert_allclose(per.numpy(), want, rtol=1e-10, atol=1e-10)
    assert abs(float(mean) - want.mean()) < 1e-10
    # the clamp and the uniform term both matter on this input (so the test would see them missing)
    unclamped = direct_loss(logits, means, target, mask, cfg.variances, cfg.log_weight_floor, cfg.uniform_weight, clamp=False)
    no_uniform = direct_loss(logits, means, target, mask, cfg.variances, cfg.log_weight_floor, 0.0)
    assert abs(unclamped[0] - want[0]) > 1e-6 or abs(unclamped[1] - want[1]) > 1e-6
    assert np.all(np.abs(no_uniform - want) > 1e-6)


def test_loss_gradient_pulls_the_nearest_mean_to_the_target() -> None:
    cfg = tiny_hi()
    target = torch.zeros(1, 4, 3, dtype=torch.float64)
    means = torch.full((1, 2, 4, 3), 0.2, dtype=torch.float64, requires_grad=True)
    logits = torch.zeros(1, 2, dtype=torch.float64)
    loss, _ = gmm_loss(logits, means, target, torch.ones(1, 2, dtype=torch.bool), cfg)
    loss.backward()
    assert torch.all(means.grad > 0)  # gradient descent moves the means towards 0


def test_gaussian_nll_matches_scipy_free_formula() -> None:
    rng = np.random.default_rng(1)
    w = rng.dirichlet(np.ones(5))[None]
    mu = rng.normal(0, 0.1, (1, 5, 4, 3))
    x = rng.normal(0, 0.1, (1, 4, 3))
    s = 0.07
    dens = sum(w[0, i] * np.prod(np.exp(-0.5 * ((x[0] - mu[0, i]) / s) ** 2) / (np.sqrt(2 * np.pi) * s)) for i in range(5))
    got = gaussian_nll(torch.tensor(np.log(w)), torch.tensor(mu), torch.tensor(x), s)
    assert abs(float(got[0]) + np.log(dens)) < 1e-9
