"""The decoders' multiplicative first layer and the separable decoders: against direct computations,
what they represent that the additive MLP does not in a few steps, and the options through SeCBADPPO."""

import numpy as np
import pytest
import torch
from test_secbad_ppo import grid_env, small_model, trains_and_reloads

from sb3_secbad.belief import BeliefVAE
from sb3_secbad.belief.vae import ConditionalMLP, SeparableMLP


def held_out_error(mlp, train, held_out, steps: int, lr: float) -> float:
    """Fit ``mlp(inputs, latent)`` to ``train = (inputs, latent, target)`` by full-batch Adam for
    ``steps`` steps and return its mean squared error on ``held_out``."""
    optimizer = torch.optim.Adam(mlp.parameters(), lr=lr)
    for _ in range(steps):
        loss = ((mlp(*train[:2]) - train[2]) ** 2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        return float(((mlp(*held_out[:2]) - held_out[2]) ** 2).mean())


def test_the_product_term_equals_a_direct_computation_broadcast_over_latents():
    torch.manual_seed(0)
    mlp = ConditionalMLP(4, 3, 2, (8, 5), multiplicative=True)
    inputs, latent = torch.randn(6, 4), torch.randn(6, 7, 3)  # 7 latents (candidates) per input row
    linear = torch.nn.functional.linear
    x, c = inputs[:, None, :], latent
    pre = (
        linear(x, mlp.input_layer.weight, mlp.input_layer.bias)
        + linear(c, mlp.latent_layer.weight)
        + linear(x, mlp.input_gate.weight, mlp.input_gate.bias) * linear(c, mlp.latent_gate.weight, mlp.latent_gate.bias)
    )
    hidden = torch.relu(linear(torch.relu(pre), mlp.head[0].weight, mlp.head[0].bias))
    direct = linear(hidden, mlp.head[2].weight, mlp.head[2].bias)
    torch.testing.assert_close(mlp(inputs, latent), direct)
    # without the option the same layers less the gates: the additive MLP
    additive = ConditionalMLP(4, 3, 2, (8, 5))
    assert additive.input_gate is None and additive.latent_gate is None
    with pytest.raises(ValueError, match="multiplicative: the product term multiplies inputs and latent; got input_dim=0"):
        ConditionalMLP(0, 3, 2, multiplicative=True)


def test_a_product_of_step_and_context_is_learned_better_with_the_product_term():
    """AntDir's task reward is the velocity along the context's direction, v . d(c): the target here.
    Same sizes, data, steps and seeds: on held-out points the multiplicative layer's error is below
    0.6 x the additive's for every seed (0.27-0.54 measured)."""

    def data(seed):
        generator = torch.Generator().manual_seed(seed)
        velocity, angle = torch.randn(512, 2, generator=generator), torch.rand(512, 1, generator=generator) * 2 * np.pi
        direction = torch.cat([torch.cos(angle), torch.sin(angle)], dim=1)
        return velocity, direction, (velocity * direction).sum(dim=1, keepdim=True)

    train, held_out = data(1), data(5)
    for seed in (2, 3, 4):
        errors = {}
        for multiplicative in (False, True):
            torch.manual_seed(seed)
            mlp = ConditionalMLP(2, 2, 1, (16,), multiplicative=multiplicative)
            errors[multiplicative] = held_out_error(mlp, train, held_out, steps=300, lr=1e-2)
        assert errors[True] < 0.6 * errors[False], (seed, errors)


def test_the_vae_option_reaches_the_transition_decoders_only():
    vae = BeliefVAE(3, 2, context_dim=1, latent_dim=2, decode_state=True, decoder_interaction="multiplicative")
    assert vae.reward_decoder.input_gate is not None and vae.state_decoder.input_gate is not None
    assert vae.context_decoder.input_gate is None  # the context decoder has no step inputs
    assert BeliefVAE(3, 2).reward_decoder.input_gate is None  # the paper's additive MLP by default
    with pytest.raises(
        ValueError, match=r"decoder_interaction: expected one of \['additive', 'multiplicative', 'separable'\], got 'x'"
    ):
        BeliefVAE(3, 2, decoder_interaction="x")


def test_secbad_ppo_trains_saves_and_loads_a_multiplicative_model(tmp_path):
    model = small_model(env=grid_env(max_episode_steps=20), vae_kwargs=dict(decoder_interaction="multiplicative"))

    def gate(model):
        return [model.policy.vae.reward_decoder.latent_gate.weight]

    loaded = trains_and_reloads(model, gate, tmp_path, "multiplicative")
    assert loaded.policy.vae.decoder_interaction == "multiplicative"


def test_the_separable_decoder_equals_a_direct_computation_broadcast_over_latents():
    torch.manual_seed(0)
    mlp = SeparableMLP(4, 3, 2, (8, 5), rank=3)
    inputs, latent = torch.randn(6, 4), torch.randn(6, 7, 3)  # 7 latents (candidates) per input row

    def run(layers, x):  # Linear, ReLU, Linear, ReLU, Linear
        for index, layer in enumerate(layers):
            x = layer(x) if index % 2 == 0 else torch.relu(x)
        return x

    expected = torch.zeros(6, 7, 2)
    for row in range(6):
        observed = run(mlp.input_net, inputs[row]).reshape(4, 2)  # (rank + 1, output)
        for candidate in range(7):
            factors = run(mlp.latent_net, latent[row, candidate]).reshape(3, 2)
            for output in range(2):
                total = observed[0, output]
                for k in range(3):
                    total = total + observed[k + 1, output] * factors[k, output]
                expected[row, candidate, output] = total
    torch.testing.assert_close(mlp(inputs, latent), expected)
    assert mlp(inputs, latent[:, 0]).shape == (6, 2)  # one latent per row: no extra dimension
    with pytest.raises(ValueError, match="input_dim: a separable decoder multiplies inputs and latent; expected >= 1, got 0"):
        SeparableMLP(0, 3, 2)
    with pytest.raises(ValueError, match="rank: expected an integer >= 1, got 0"):
        SeparableMLP(4, 3, 2, rank=0)


def test_antdirs_task_reward_is_learned_better_by_the_separable_decoder():
    """AntDir's task term ``v . d(c) - 0.2 |v . d_perp(c)|`` from the velocity and the angle (as a
    latent): same hidden sizes, data, steps and seeds, held-out error of the separable decoder
    below 0.65 x the additive MLP's (mean squared) for every seed (0.45-0.56 measured)."""

    def data(seed):
        generator = torch.Generator().manual_seed(seed)
        velocity, angle = torch.randn(1024, 2, generator=generator), torch.rand(1024, 1, generator=generator) * 2 * np.pi
        direction = torch.cat([torch.cos(angle), torch.sin(angle)], dim=1)
        across = torch.cat([-torch.sin(angle), torch.cos(angle)], dim=1)
        task = (velocity * direction).sum(1) - 0.2 * (velocity * across).sum(1).abs()
        return velocity, angle, task.unsqueeze(1)

    train, held_out = data(1), data(5)
    for seed in (2, 3, 4):
        errors = {}
        for name, build in (
            ("additive", lambda: ConditionalMLP(2, 1, 1, (32, 32))),
            ("separable", lambda: SeparableMLP(2, 1, 1, (32, 32), rank=8)),
        ):
            torch.manual_seed(seed)
            errors[name] = held_out_error(build(), train, held_out, steps=600, lr=3e-3)
        assert errors["separable"] < 0.65 * errors["additive"], (seed, errors)


def test_the_separable_option_reaches_the_transition_decoders_only():
    vae = BeliefVAE(3, 2, context_dim=1, latent_dim=2, decode_state=True, decoder_interaction="separable", decoder_rank=5)
    assert isinstance(vae.reward_decoder, SeparableMLP) and isinstance(vae.state_decoder, SeparableMLP)
    assert vae.reward_decoder.rank == 5 and vae.state_decoder.rank == 5
    assert isinstance(vae.context_decoder, ConditionalMLP)  # the context decoder has no step inputs
    with pytest.raises(ValueError, match="decoder_rank: expected an integer >= 1, got 0"):
        BeliefVAE(3, 2, decoder_interaction="separable", decoder_rank=0)


def test_secbad_ppo_trains_saves_and_loads_a_separable_model(tmp_path):
    model = small_model(env=grid_env(max_episode_steps=20), vae_kwargs=dict(decoder_interaction="separable", decoder_rank=4))

    def factors(model):
        return [model.policy.vae.reward_decoder.latent_net[-1].weight]

    loaded = trains_and_reloads(model, factors, tmp_path, "separable")
    assert loaded.policy.vae.decoder_interaction == "separable" and loaded.policy.vae.decoder_rank == 4
    torch.testing.assert_close(loaded.policy.vae.reward_decoder.latent_net[-1].weight, factors(model)[0])
