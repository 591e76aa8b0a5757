"""The 1-D conditional U-Net: shapes, conditioning, gradients."""

from __future__ import annotations

import pytest
import torch

from tests.training.diffusion_fixtures import one_torch_thread  # noqa: F401  (fixture)
from training.nn.unet1d import ConditionalUnet1D

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.mark.parametrize(("down_dims", "horizon"), [((16,), 5), ((16, 32), 16), ((16, 32, 64), 16), ((8, 16, 32, 64), 24)])
def test_output_shape_matches_input(down_dims, horizon):
    net = ConditionalUnet1D(action_dim=7, global_cond_dim=11, down_dims=down_dims, n_groups=8, step_embed_dim=16)
    x = torch.randn(2, horizon, 7)
    out = net(x, torch.tensor([0, 99]), torch.randn(2, 11))
    assert out.shape == x.shape
    # a scalar timestep broadcasts over the batch
    assert net(x, torch.tensor(5), torch.randn(2, 11)).shape == x.shape


def test_horizon_must_divide_by_the_downsampling():
    net = ConditionalUnet1D(3, 4, (8, 16, 32))
    with pytest.raises(ValueError, match="horizon 6"):
        net(torch.randn(1, 6, 3), torch.tensor([1]), torch.randn(1, 4))


def test_widths_must_divide_into_groups():
    with pytest.raises(ValueError, match="n_groups"):
        ConditionalUnet1D(3, 4, (12, 24), n_groups=8)


def test_output_depends_on_timestep_and_condition_per_sample():
    torch.manual_seed(0)
    net = ConditionalUnet1D(4, 6, (16, 32), step_embed_dim=16)
    x = torch.randn(1, 8, 4).repeat(3, 1, 1)
    cond = torch.randn(1, 6).repeat(3, 1)
    cond[1] += 1.0
    t = torch.tensor([10, 10, 80])
    out = net(x, t, cond)
    assert not torch.allclose(out[0], out[1])  # condition changes it (FiLM)
    assert not torch.allclose(out[0], out[2])  # diffusion step changes it
    # per-sample: sample 0 alone gives the same result as inside the batch (no cross-sample mixing)
    torch.testing.assert_close(net(x[:1], t[:1], cond[:1]), out[:1], rtol=1e-5, atol=1e-6)


def test_gradient_reaches_every_parameter():
    torch.manual_seed(0)
    net = ConditionalUnet1D(5, 9, (16, 32, 64), step_embed_dim=16)
    net(torch.randn(4, 16, 5), torch.randint(0, 100, (4,)), torch.randn(4, 9)).square().mean().backward()
    for name, p in net.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
