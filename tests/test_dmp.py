"""DMP rollout (Eqs. 7.2-7.5) and imitation by locally weighted regression."""

import math

import pytest
import torch

from imagery.motor import DMP, critically_damped, fit_dmp, pack_parameters, phase, unpack_parameters


def _random_ends(gen, batch, dtype, scale=0.8):
    y0 = (torch.rand(*batch, 7, generator=gen, dtype=torch.float64) * 2 - 1) * scale
    goal = (torch.rand(*batch, 7, generator=gen, dtype=torch.float64) * 2 - 1) * scale
    return y0.to(dtype), goal.to(dtype)


def _min_jerk(y0, goal, t, duration):
    s = t / duration
    profile = 10 * s**3 - 15 * s**4 + 6 * s**5
    return y0 + (goal - y0) * profile[:, None]


def test_defaults_resolve_damping_and_phase():
    dmp = DMP()
    assert dmp.beta_y == pytest.approx(dmp.alpha_y / 4)
    assert float(phase(torch.tensor(dmp.duration), dmp.alpha_x)) == pytest.approx(0.01)
    assert dmp.n_steps == 200 and dmp.n_params == 35
    # Centres evenly spaced in time: successive ratios c_{i+1} / c_i are equal.
    ratios = dmp.centres[1:] / dmp.centres[:-1]
    assert torch.allclose(ratios, ratios[0].expand_as(ratios))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_zero_weights_follow_critically_damped_closed_form(dtype):
    dmp = DMP()
    gen = torch.Generator().manual_seed(0)
    y0, goal = _random_ends(gen, (8,), dtype)
    y = dmp.rollout(y0, goal, torch.zeros(8, 7, 4, dtype=dtype))
    exact = critically_damped(y0, goal, dmp.times.to(dtype), dmp.alpha_y)
    error = (y - exact).abs() / (goal - y0).abs()[..., None, :]
    assert error.max() < 0.01
    # The exact step propagator makes it agree to rounding, far inside the 1 % asked.
    assert error.max() < (1e-5 if dtype == torch.float32 else 1e-10)


def test_tau_slows_the_spring_damper_to_its_closed_form_at_alpha_over_tau():
    """tau^2 y'' = alpha_y (beta_y (g - y) - tau y') + f: with zero weights, the critically
    damped closed form with gain alpha_y / tau."""
    dmp = DMP(tau=2.0)
    gen = torch.Generator().manual_seed(0)
    y0, goal = _random_ends(gen, (8,), torch.float64)
    y = dmp.rollout(y0, goal, torch.zeros(8, 7, 4, dtype=torch.float64))
    exact = critically_damped(y0, goal, dmp.times, dmp.alpha_y / dmp.tau)
    assert ((y - exact).abs() / (goal - y0).abs()[..., None, :]).max() < 1e-10


def test_tau_is_eq_7_2_with_gains_over_tau_and_forcing_over_tau_squared():
    """A DMP of tau = 2 s moves as the seed's Eq. 7.2 with alpha_y / 2, beta_y / 2 and a quarter of the forcing."""
    gen = torch.Generator().manual_seed(3)
    y0, goal = _random_ends(gen, (6,), torch.float64)
    weights = torch.randn(6, 7, 4, generator=gen, dtype=torch.float64) * 80
    scaled = DMP(tau=2.0).rollout(y0, goal, weights)
    assert torch.allclose(scaled, DMP(alpha_y=12.5).rollout(y0, goal, weights / 4), atol=1e-12)


def test_a_dmp_timed_by_its_duration_moves_when_its_smart_move_does():
    """Imitating a minimum-jerk reach (fastest at 1 s of 2 s, the smart move's profile): at tau = 1
    the stiff spring runs ahead of the demonstration and is fastest within 0.1 s; at tau = the
    duration it is fastest near the demonstration's middle and imitates it more closely
    (measured: fastest at 0.05 s and 0.76 s, relative error 0.091 and 0.051)."""
    gen = torch.Generator().manual_seed(6)
    y0, goal = _random_ends(gen, (), torch.float32)
    fastest, error = {}, {}
    for tau in (1.0, 2.0):
        dmp = DMP(tau=tau)
        demo = _min_jerk(y0, goal, dmp.times.float(), dmp.duration)
        y = dmp.rollout(y0, *fit_dmp(dmp, demo))
        fastest[tau] = float((y[1:] - y[:-1]).abs().amax(-1).argmax()) * dmp.dt
        error[tau] = float((((y - demo) ** 2).mean(dim=0).sqrt() / (goal - y0).abs()).max())
    assert fastest[1.0] < 0.1 and 0.6 < fastest[2.0] < 1.0
    assert error[2.0] < 0.06 < error[1.0]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("duration,dt", [(2.0, 0.01), (1.0, 0.005)])
def test_shape_dtype_and_exact_start(dtype, duration, dt):
    dmp = DMP(duration=duration, dt=dt)
    gen = torch.Generator().manual_seed(1)
    y0, goal = _random_ends(gen, (2, 5), dtype)
    weights = torch.randn(2, 5, 7, 4, generator=gen, dtype=torch.float64).to(dtype) * 50
    y = dmp.rollout(y0, goal, weights)
    assert y.shape == (2, 5, round(duration / dt) + 1, 7)
    assert y.dtype == dtype and y.device == y0.device
    assert torch.equal(y[..., 0, :], y0)


def test_batch_equals_samples_one_by_one_and_broadcasts():
    dmp = DMP()
    gen = torch.Generator().manual_seed(2)
    y0, goal = _random_ends(gen, (3, 4), torch.float64)
    weights = torch.randn(3, 4, 7, 4, generator=gen, dtype=torch.float64) * 100
    batched = dmp.rollout(y0, goal, weights)
    for i in range(3):
        for j in range(4):
            single = dmp.rollout(y0[i, j], goal[i, j], weights[i, j])
            assert torch.allclose(batched[i, j], single, rtol=0, atol=1e-12)
    # One start posture shared by a (3, 4) batch of goals and weights.
    shared = dmp.rollout(y0[0, 0], goal, weights)
    assert shared.shape == batched.shape
    assert torch.allclose(shared[1, 2], dmp.rollout(y0[0, 0], goal[1, 2], weights[1, 2]), atol=1e-12)


def test_converges_to_goal():
    dmp = DMP()
    gen = torch.Generator().manual_seed(3)
    y0, goal = _random_ends(gen, (64,), torch.float32)
    weights = torch.randn(64, 7, 4, generator=gen) * 50
    y = dmp.rollout(y0, goal, weights)
    assert ((y[:, -1] - goal).abs() / (goal - y0).abs()).max() < 0.03
    # The forcing actually changes the path on the way.
    plain = dmp.rollout(y0, goal, torch.zeros_like(weights))
    assert (y - plain).abs().max() > 0.1


def test_differentiable_in_weights_goal_and_start():
    dmp = DMP()
    gen = torch.Generator().manual_seed(4)
    y0, goal = _random_ends(gen, (5,), torch.float32)
    weights = (torch.randn(5, 7, 4, generator=gen) * 30).requires_grad_()
    y0.requires_grad_()
    goal.requires_grad_()
    dmp.rollout(y0, goal, weights)[..., -1, :].sum().backward()
    for grad in (weights.grad, goal.grad, y0.grad):
        assert torch.isfinite(grad).all() and grad.abs().sum() > 0
    # Analytic gradients agree with finite differences on a small float64 DMP.
    small = DMP(n_joints=2, n_basis=3, duration=0.3, dt=0.01)
    args = (
        torch.tensor([0.1, -0.2], dtype=torch.float64, requires_grad=True),
        torch.tensor([0.5, 0.3], dtype=torch.float64, requires_grad=True),
        torch.randn(2, 3, generator=gen, dtype=torch.float64).mul(20).requires_grad_(),
    )
    assert torch.autograd.gradcheck(small.rollout, args)


def test_imitation_of_own_rollout():
    dmp = DMP()
    gen = torch.Generator().manual_seed(5)
    y0, goal = _random_ends(gen, (32,), torch.float64)
    weights = torch.randn(32, 7, 4, generator=gen, dtype=torch.float64) * 30
    demo = dmp.rollout(y0, goal, weights)
    fit_goal, fit_weights = fit_dmp(dmp, demo)
    assert torch.equal(fit_goal, demo[:, -1])
    rms = ((dmp.rollout(y0, fit_goal, fit_weights) - demo) ** 2).mean(dim=-2).sqrt()
    relative = rms / (goal - y0).abs()
    # Measured: median 0.007, max 0.030. Per-basis LWR is a weighted average, not an
    # exact projection, so it smooths the demonstrated forcing slightly.
    assert relative.median() < 0.01
    assert relative.max() < 0.05


@pytest.mark.parametrize("n_basis,tolerance", [(4, 0.12), (20, 0.02)])
def test_imitation_of_minimum_jerk_demo(n_basis, tolerance):
    dmp = DMP(n_basis=n_basis)
    gen = torch.Generator().manual_seed(6)
    y0, goal = _random_ends(gen, (), torch.float32)
    demo = _min_jerk(y0, goal, dmp.times.float(), dmp.duration)
    fit_goal, fit_weights = fit_dmp(dmp, demo)
    y = dmp.rollout(y0, fit_goal, fit_weights)
    relative = ((y - demo) ** 2).mean(dim=0).sqrt() / (goal - y0).abs()
    # Measured 0.091 (4 basis functions, the model's choice) and 0.014 (20): 4 Gaussians
    # cannot hold back a stiff spring-damper (alpha_y = 25 /s) along a 2 s bell-shaped
    # velocity profile exactly, and more basis functions close the gap.
    assert relative.max() < tolerance
    # The DMP trails the demonstration's last slow approach a little (measured 2.7 % and
    # 0.1 % of the amplitude at the final sample).
    assert ((y[-1] - goal) / (goal - y0)).abs().max() < 0.05


def test_imitation_of_still_joint_gives_zero_weights():
    dmp = DMP()
    y0 = torch.full((7,), 0.2)
    goal = torch.linspace(-0.5, 0.5, 7)
    goal[3] = y0[3]
    demo = _min_jerk(y0, goal, dmp.times.float(), dmp.duration)
    _, weights = fit_dmp(dmp, demo)
    assert torch.isfinite(weights).all()
    assert torch.equal(weights[3], torch.zeros(4))


def test_pack_unpack_round_trip():
    goal = torch.randn(3, 7)
    weights = torch.randn(3, 7, 4)
    theta = pack_parameters(goal, weights)
    assert theta.shape == (3, 35)
    back_goal, back_weights = unpack_parameters(theta, 7, 4)
    assert torch.equal(back_goal, goal) and torch.equal(back_weights, weights)


def test_bad_inputs_raise_value_error():
    dmp = DMP()
    y0, goal, weights = torch.zeros(7), torch.ones(7), torch.zeros(7, 4)
    with pytest.raises(ValueError, match=r"y0 must have shape \(\.\.\., 7\)"):
        dmp.rollout(torch.zeros(6), goal, weights)
    with pytest.raises(ValueError, match=r"weights must have shape \(\.\.\., 7, 4\)"):
        dmp.rollout(y0, goal, torch.zeros(7, 5))
    with pytest.raises(ValueError, match="goal contains non-finite"):
        dmp.rollout(y0, torch.tensor([math.nan] + [0.0] * 6), weights)
    with pytest.raises(ValueError, match="do not broadcast"):
        dmp.rollout(torch.zeros(2, 7), torch.ones(3, 7), weights)
    with pytest.raises(ValueError, match="dtype"):
        dmp.rollout(y0.double(), goal, weights)
    with pytest.raises(ValueError, match=r"trajectory must have shape \(\.\.\., 201, 7\)"):
        fit_dmp(dmp, torch.zeros(100, 7))
    with pytest.raises(ValueError, match="trajectory contains non-finite"):
        fit_dmp(dmp, torch.full((201, 7), math.inf))
    with pytest.raises(ValueError, match=r"theta must have shape \(\.\.\., 35\)"):
        unpack_parameters(torch.zeros(34), 7, 4)


@pytest.mark.parametrize(
    "options,message",
    [
        ({"n_joints": 0}, "n_joints"),
        ({"n_basis": 1}, "n_basis"),
        ({"n_basis": 4.0}, "n_basis"),
        ({"duration": -1.0}, "duration"),
        ({"dt": math.nan}, "dt"),
        ({"alpha_y": 0.0}, "alpha_y"),
        ({"beta_y": -1.0}, "beta_y"),
        ({"alpha_x": math.inf}, "alpha_x"),
        ({"tau": 0.0}, "tau"),
        ({"tau": math.nan}, "tau"),
        ({"duration": 1.0, "dt": 0.3}, "whole multiple"),
    ],
)
def test_bad_options_raise_value_error(options, message):
    with pytest.raises(ValueError, match=message):
        DMP(**options)
