"""The SeCBAD VAE (paper §3.1.1, appendix A-B): an encoder q_phi(c | transitions of the current
segment) and decoders p_theta for transitions, rewards and the observable context.

Encoder (VariBAD's layout): per-step embeddings of ``s_t`` (32), ``a_{t-1}`` (16), ``r_{t-1}`` (16)
with ReLU, a GRU cell (128) and linear heads for the mean and log-variance of a diagonal Gaussian
latent. A segment with no transition yet has the prior N(0, I) as its belief (not the heads at the
initial hidden state), so a new segment's belief is the prior exactly. With ``encoder="factors"``
(not the paper's) the GRU and heads give way to a product of the prior and one Gaussian factor per
transition (:class:`GaussianFactorEncoder`): the encoder state is the running sum of the factors, and
the belief the exact posterior under them, so a segment's evidence adds up by construction;
``encoder="reward_factors"`` adds to each transition's factor its reward's exact factor under a
reward linear in the context given the rest of the step. ``encode_previous_state=True`` (not the
paper's) gives the encoder ``s_{t-1}`` as well, which the reward decoder already reads.

Decoders (MLPs [64, 32] with ReLU, diagonal Gaussians):

- transition  ``p(s_t | s_{t-1}, a_{t-1}, c)``
- reward      ``p(r_{t-1} | s_{t-1}, a_{t-1}, s_t, c)``
- context     ``p(x_t | c)`` (training only)

Change head (``change_head=True``, off by default; not in the paper): an MLP [64, 32] that reads a
candidate segment's encoder state (its GRU hidden state and ``log(1 + count)``; with
``change_head_input="belief"`` its belief's mean and log-variance instead of the hidden state) and the next
transition ``(s_{t-1}, a_{t-1}, r_{t-1}, s_t)``, and returns the logit of "this transition starts a
new segment". It is trained on the segment starts that training sees in ``info`` (DynaMITE-RL's
session-termination prediction, Liang et al. 2024, here per candidate segment) and used by the
trajectory posterior to split each candidate's mass between growing and restarting
(:class:`~sb3_secbad.belief.OnlineBeliefEstimator`). With ``change_surprise=True`` it also reads how
much better the candidate's belief explains the transition than the prior does: ``asinh`` of the
decoders' log-likelihood of the transition at the belief's mean minus at the prior's mean (0), a
fixed feature (no gradient reaches the decoders through it), the same in training and online.

Session prior (``session_prior=True``, DynaMITE-RL's prior latent conditioning): an MLP [64, 32]
from the previous session's final belief ``(mean, logvar)`` to the mean and log-variance of the next
session's prior, ``p(c_i | c_{i-1})``, the KL target of the belief at a session start
(:func:`~sb3_secbad.belief.segment_elbo`).

Each decoder can be switched off. Their noise (``decoder_noise``): ``"unit"``, identity covariance (paper
§3.3; VariBAD's MSE loss is this up to a constant); ``"learned"``, one learned log-std per output
dimension; ``"heteroscedastic"``, a log-std head beside the mean, a function of the same inputs;
``"student_t"``, a Student-t with a learned log-scale and learned degrees of freedom per output
dimension (heavy tails: a burst of large residuals weighs less than under a Gaussian of the same
scale, while small ones weigh as much); ``"heteroscedastic_student_t"``, a Student-t whose log-scale
is a head beside the mean (as ``"heteroscedastic"``) with learned degrees of freedom per output
dimension (an error that grows with the step, such as a reward noise in proportion to the speed,
and the heavy tails at once).
The ELBO's terms and the predictive of Eq. 6 that weighs the segment-length candidates are the same
log-likelihoods: with a learned noise a surprise of 3 noise stds weighs as such whatever the
reward's scale (``benchmarks/bench_calibration.py`` measures how well calibrated the result is).
Log-stds are soft-clamped to :data:`LOG_STD_BOUNDS`.

The first layer of a decoder is split into a part for the observed inputs and a part for the
latent, so that scoring many latent samples of many candidates against one transition evaluates the
observed part once (:class:`ConditionalMLP`).
"""

import math
from typing import Optional, Sequence, Tuple

import torch
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn
from torch.distributions import Distribution, Normal, StudentT

_LOG_2PI = math.log(2.0 * math.pi)

#: range of the encoder's log-variance: the KL divides by ``exp(prior_logvar)`` and the Monte-Carlo
#: predictive multiplies by ``exp(0.5 * logvar)``, so an unbounded head could reach inf/NaN
LOGVAR_BOUNDS = (-20.0, 5.0)
#: range of a decoder's learned log-std (std 1e-3 .. e^2): a deterministic target would otherwise
#: drive the std to 0 and every later residual to an infinite surprise
LOG_STD_BOUNDS = (-6.9, 2.0)
#: range of the Student-t noise's ``log(dof - 2)`` (dof 2.1 .. 102: the variance stays finite, and
#: past 100 it is a Gaussian in all but name)
LOG_DOF_BOUNDS = (-2.3, 4.6)
#: degrees of freedom of the Student-t noise at the start of training
INITIAL_DOF = 5.0
#: the change head's probability of a segment start before training (the paper's hazard 1/80)
INITIAL_CHANGE_PROBABILITY = 1.0 / 80.0
#: the decoders' noise models
DECODER_NOISE = ("unit", "learned", "heteroscedastic", "student_t", "heteroscedastic_student_t")
#: the noise models whose log-std (log-scale) is a head of the decoder
_SCALE_HEAD_NOISE = ("heteroscedastic", "heteroscedastic_student_t")
#: the noise models with learned degrees of freedom
_STUDENT_T_NOISE = ("student_t", "heteroscedastic_student_t")
#: how the transition decoders combine the step's quantities and the latent context
DECODER_INTERACTIONS = ("additive", "multiplicative", "separable")
#: how the encoder aggregates a segment's transitions: the paper's GRU, a product of Gaussian factors,
#: or those factors with each reward's exact factor under a reward linear in the context
ENCODERS = ("gru", "factors", "reward_factors")
#: hidden units of the reward factor's MLP (``encoder="reward_factors"``)
REWARD_FACTOR_HIDDEN = 64
#: what the change head reads of a candidate segment: its encoder state, or its belief (mean, log-variance)
CHANGE_HEAD_INPUTS = ("encoder_state", "belief")


def soft_clamp(values: torch.Tensor, low: float, high: float) -> torch.Tensor:
    """A smooth clamp to ``[low, high]`` (``high - softplus(high - x)``, then the same from below):
    nearly the identity well inside the range (off by ``softplus(-distance)``, 5e-5 at a distance
    of 10), never outside it, and with a non-zero gradient everywhere, unlike ``torch.clamp``."""
    capped = high - nn.functional.softplus(high - values)
    return low + nn.functional.softplus(capped - low)


def gaussian_log_likelihood(target: torch.Tensor, mean: torch.Tensor, log_std: Optional[torch.Tensor] = None) -> torch.Tensor:
    """log N(target; mean, diag(exp(2 log_std))) summed over the last dimension; the identity
    covariance when ``log_std`` is ``None``."""
    if log_std is None:
        return -0.5 * (((target - mean) ** 2).sum(dim=-1) + target.shape[-1] * _LOG_2PI)
    standardized = (target - mean) * torch.exp(-log_std)
    return -0.5 * (standardized**2 + 2.0 * log_std + _LOG_2PI).sum(dim=-1)


def student_t_log_likelihood(
    target: torch.Tensor, mean: torch.Tensor, log_scale: torch.Tensor, dof: torch.Tensor
) -> torch.Tensor:
    """log of the Student-t density (location ``mean``, scale ``exp(log_scale)``, ``dof`` degrees of
    freedom, independent dimensions), summed over the last dimension. Written out rather than
    ``torch.distributions.StudentT(...).log_prob`` (which the tests check it against): the online
    estimator scores every candidate with it each step, and a distribution object per call (its
    argument checks and broadcasting) costs more than the formula."""
    standardized = (target - mean) * torch.exp(-log_scale)
    log_normaliser = torch.lgamma(0.5 * (dof + 1.0)) - torch.lgamma(0.5 * dof) - 0.5 * torch.log(dof * math.pi)
    log_density = log_normaliser - log_scale - 0.5 * (dof + 1.0) * torch.log1p(standardized**2 / dof)
    return log_density.sum(dim=-1)


def broadcast_over_latents(observed: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """``observed (*batch, F)`` viewed as ``(*batch, 1, ..., 1, F)`` against ``like (*batch, *extra, G)``:
    a function of the step's inputs, computed once per row, broadcast over the latents' extra
    dimensions (candidates, samples, a codebook)."""
    return observed.reshape(observed.shape[:-1] + (1,) * (like.ndim - observed.ndim) + observed.shape[-1:])


class ConditionalMLP(nn.Module):
    """MLP ``f([inputs, latent])`` whose first layer is ``W_x inputs + W_c latent``, so that the
    ``inputs`` part is computed once and broadcast over any number of latents.

    With ``multiplicative`` the first layer also has a product term,
    ``W_x inputs + W_c latent + (U_x inputs + u) * (U_c latent + v)`` (elementwise): a reward that is
    a product of the step's quantities and the context (AntDir's velocity along a direction,
    ``v . d(c)``) is then one unit of the first layer, where the additive layer needs the ReLU
    layers to approximate the product. Still computed once per input and broadcast over latents.

    :param input_dim: size of the observed inputs (0: the MLP sees only the latent)
    :param latent_dim: size of the latent
    :param output_dim: size of the output (the Gaussian mean)
    :param hidden_sizes: hidden layer sizes, ReLU
    :param multiplicative: add the product term to the first layer (needs ``input_dim`` > 0)
    """

    def __init__(
        self,
        input_dim: int,
        latent_dim: int,
        output_dim: int,
        hidden_sizes: Sequence[int] = (64, 32),
        multiplicative: bool = False,
    ):
        super().__init__()
        if len(hidden_sizes) == 0:
            raise ValueError("hidden_sizes: expected at least one hidden layer, got ()")
        if multiplicative and input_dim == 0:
            raise ValueError("multiplicative: the product term multiplies inputs and latent; got input_dim=0")
        first = hidden_sizes[0]
        self.input_layer = nn.Linear(input_dim, first) if input_dim > 0 else None
        self.latent_layer = nn.Linear(latent_dim, first, bias=self.input_layer is None)
        self.input_gate = nn.Linear(input_dim, first) if multiplicative else None
        self.latent_gate = nn.Linear(latent_dim, first) if multiplicative else None
        layers = []
        for size_in, size_out in zip(hidden_sizes[:-1], hidden_sizes[1:]):
            layers += [nn.Linear(size_in, size_out), nn.ReLU()]
        layers.append(nn.Linear(hidden_sizes[-1], output_dim))
        self.head = nn.Sequential(*layers)

    def forward(self, inputs: Optional[torch.Tensor], latent: torch.Tensor) -> torch.Tensor:
        """
        :param inputs: ``(*batch, input_dim)``, or ``None`` when ``input_dim`` is 0
        :param latent: ``(*batch, *extra, latent_dim)``: extra dimensions (candidates, samples)
            broadcast against ``inputs``
        :return: ``(*batch, *extra, output_dim)``
        """
        pre = self.latent_layer(latent)
        if self.input_layer is not None:
            pre = pre + broadcast_over_latents(self.input_layer(inputs), pre)
        if self.input_gate is not None:
            pre = pre + broadcast_over_latents(self.input_gate(inputs), pre) * self.latent_gate(latent)
        return self.head(torch.relu(pre))


class SeparableMLP(nn.Module):
    """A decoder that is a sum of ``rank`` products of a function of the step's inputs and a function
    of the latent (not the paper's), per output dimension ``d``:

        ``f_d(x, c) = u_0d(x) + sum_k u_kd(x) w_kd(c)``

    with ``u`` and ``w`` two ReLU MLPs (``hidden_sizes`` each). Any continuous function of ``(x, c)``
    on a bounded set is such a sum for a large enough rank; a reward that is a product of the step's
    quantities and the context is one of low rank (AntDir's ``v . d(c)`` has rank 2, the sideways
    term ``|v . d_perp(c)|`` a Fourier series in the angle of rank 2 per harmonic), so the decoder
    represents the context's effect exactly where the concatenation MLP approximates the product
    through its ReLU layers. ``u(x)`` is computed once per input row and broadcast, so scoring many
    latents (candidates, a codebook) costs ``w``'s MLP and one product per latent. Same interface as
    :class:`ConditionalMLP`.

    :param input_dim: size of the observed inputs (>= 1)
    :param latent_dim: size of the latent
    :param output_dim: size of the output
    :param hidden_sizes: hidden layer sizes of both MLPs, ReLU
    :param rank: number of products per output dimension
    """

    def __init__(
        self, input_dim: int, latent_dim: int, output_dim: int, hidden_sizes: Sequence[int] = (64, 32), rank: int = 16
    ):
        super().__init__()
        if input_dim < 1:
            raise ValueError(f"input_dim: a separable decoder multiplies inputs and latent; expected >= 1, got {input_dim}")
        if not isinstance(rank, int) or rank < 1:
            raise ValueError(f"rank: expected an integer >= 1, got {rank!r}")
        if len(hidden_sizes) == 0:
            raise ValueError("hidden_sizes: expected at least one hidden layer, got ()")
        self.output_dim, self.rank = output_dim, rank
        self.input_net = nn.Sequential(*create_mlp(input_dim, (rank + 1) * output_dim, list(hidden_sizes)))
        self.latent_net = nn.Sequential(*create_mlp(latent_dim, rank * output_dim, list(hidden_sizes)))
        # products of two unit-scale factors summed over the rank: scaled so that the initial
        # output has about the additive MLP's scale
        with torch.no_grad():
            self.latent_net[-1].weight.mul_(rank**-0.5)
            self.latent_net[-1].bias.mul_(rank**-0.5)

    def forward(self, inputs: torch.Tensor, latent: torch.Tensor) -> torch.Tensor:
        """
        :param inputs: ``(*batch, input_dim)``
        :param latent: ``(*batch, *extra, latent_dim)``: extra dimensions broadcast against ``inputs``
        :return: ``(*batch, *extra, output_dim)``
        """
        factors = self.latent_net(latent)
        observed = broadcast_over_latents(self.input_net(inputs), factors)
        factors = factors.unflatten(-1, (self.rank, self.output_dim))
        observed = observed.unflatten(-1, (self.rank + 1, self.output_dim))
        return observed[..., 0, :] + (observed[..., 1:, :] * factors).sum(dim=-2)


class GaussianFactorEncoder(nn.Module):
    """A segment's belief as the prior N(0, I) times one Gaussian factor per transition.

    Each transition's features give an information vector ``h`` (``latent_dim``) and a low-rank
    precision ``W W^T`` (``W``: ``latent_dim x rank``); the segment's state is their running sum
    ``(sum h, sum W W^T)``, so the belief after ``n`` transitions is
    ``N(Lambda^-1 sum h, Lambda^-1)`` with ``Lambda = I + sum W W^T``: the exact posterior of a
    context that stays fixed over the segment, if each factor is that transition's likelihood.
    Evidence adds up by construction (twenty transitions that each pin a direction to 0.5 rad pin
    it to 0.5 / sqrt(20) together), where a GRU has to learn to average. A rank-1 factor is the
    natural shape of one reward's evidence about a direction (``v . d`` fixes ``d`` along ``v``
    only). Not the paper's (its encoder is the GRU); the product of per-transition Gaussians is
    PEARL's (Rakelly et al. 2019) posterior, here with full-rank sums of low-rank precisions.

    :param input_dim: size of a transition's features
    :param latent_dim: size of the latent
    :param rank: rank of each transition's precision
    :param reward_input_dim: size of the reward factor's inputs (the transition's features other
        than the reward); 0: no reward factor. With one, each transition adds the exact factor of its
        reward under ``r ~ N(b + g^T c, sigma^2)``, where ``g``, ``b`` and ``sigma`` are an MLP of those
        inputs: the reward read against the step (``v . d`` against the velocity ``v``) is a product
        that the free factor, linear in the features, cannot form
    """

    def __init__(self, input_dim: int, latent_dim: int, rank: int = 2, reward_input_dim: int = 0):
        super().__init__()
        if not isinstance(rank, int) or not 1 <= rank <= latent_dim:
            raise ValueError(f"factor_rank: expected an integer in [1, latent_dim={latent_dim}], got {rank!r}")
        self.latent_dim, self.rank = latent_dim, rank
        self.input_dim, self.reward_input_dim = input_dim, reward_input_dim
        self.head = nn.Linear(input_dim, latent_dim * (1 + rank))
        # the reward's factor: sensitivity u = g / sigma, offset b and log sigma of r ~ N(b + g^T c, sigma^2)
        self.reward_factor = (
            nn.Sequential(
                nn.Linear(reward_input_dim, REWARD_FACTOR_HIDDEN), nn.ReLU(), nn.Linear(REWARD_FACTOR_HIDDEN, latent_dim + 2)
            )
            if reward_input_dim > 0
            else None
        )
        #: size of the state: the information vector, then the precision sum (row-major)
        self.state_size = latent_dim + latent_dim * latent_dim

    @property
    def features_size(self) -> int:
        """Size of the features :meth:`increment` reads (with the reward factor's inputs and the raw reward)."""
        return self.input_dim + (self.reward_input_dim + 1 if self.reward_factor is not None else 0)

    def increment(self, features: torch.Tensor) -> torch.Tensor:
        """The state increment ``(h, vec(W W^T))`` of transitions' features ``(*batch, features_size)``.

        With the reward factor, the features end with its inputs and the raw reward ``r``, and the
        increment adds the exact factor of ``r ~ N(b + g^T c, sigma^2)`` in ``c``: information
        ``u (r - b) / sigma`` and precision ``u u^T``, with ``u = g / sigma``.
        """
        out = self.head(features[..., : self.input_dim])
        information = out[..., : self.latent_dim]
        factor = out[..., self.latent_dim :].reshape(out.shape[:-1] + (self.latent_dim, self.rank))
        if self.reward_factor is not None:
            params = self.reward_factor(features[..., self.input_dim : -1])
            sensitivity = params[..., : self.latent_dim]
            offset, log_std = params[..., self.latent_dim], soft_clamp(params[..., self.latent_dim + 1], *LOG_STD_BOUNDS)
            standardized = (features[..., -1] - offset) * torch.exp(-log_std)
            information = information + sensitivity * standardized.unsqueeze(-1)
            factor = torch.cat([factor, sensitivity.unsqueeze(-1)], dim=-1)
        precision = factor @ factor.transpose(-1, -2)
        return torch.cat([information, precision.flatten(-2)], dim=-1)

    def posterior(self, state: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """Mean and marginal variances of ``N(Lambda^-1 eta, Lambda^-1)`` for states ``(*batch, state_size)``."""
        d = self.latent_dim
        information = state[..., :d]
        precision = state[..., d:].reshape(state.shape[:-1] + (d, d))
        precision = precision + torch.eye(d, dtype=state.dtype, device=state.device)
        cholesky = torch.linalg.cholesky(precision)
        covariance = torch.cholesky_inverse(cholesky)
        mean = (covariance @ information.unsqueeze(-1)).squeeze(-1)
        return mean, torch.diagonal(covariance, dim1=-2, dim2=-1)


class BeliefVAE(nn.Module):
    """Encoder q_phi and decoders p_theta of SeCBAD (Eq. 2-4).

    :param obs_dim: state size
    :param action_dim: action size (one-hot for discrete actions)
    :param context_dim: size of the observable context x (0: no context decoder)
    :param latent_dim: size of the latent context c (paper: 5; 10 for the Ant tasks)
    :param state_embedding: state embedding size
    :param action_embedding: action embedding size
    :param reward_embedding: reward embedding size
    :param hidden_size: GRU size (``encoder="gru"``)
    :param encoder: how a segment's transitions become its belief, one of :data:`ENCODERS`:
        ``"gru"`` (the paper's GRU over the embeddings, with linear mean and log-variance heads) or
        ``"factors"`` (a product of the prior and one Gaussian factor per transition,
        :class:`GaussianFactorEncoder`; not the paper's) or ``"reward_factors"`` (those factors
        times each reward's exact factor under a reward linear in the context given the step's
        other quantities, ``GaussianFactorEncoder(reward_input_dim=...)``; not the paper's). The
        encoder state (``hidden_size``) of both is ``latent_dim * (1 + latent_dim)``
    :param factor_rank: rank of each transition's free precision under ``encoder="factors"`` and
        ``"reward_factors"`` (the reward factor adds one more rank)
    :param change_head_input: what the change head reads of a candidate segment, one of
        :data:`CHANGE_HEAD_INPUTS`: ``"encoder_state"`` (the hidden state) or ``"belief"`` (the
        belief's mean and log-variance, the same size whatever the encoder; under
        ``encoder="factors"`` the state is a sum that grows with the segment, the belief is not);
        both with ``log(1 + count)``
    :param embedding_layers: hidden sizes of an MLP over the concatenated state, action and reward
        embeddings, whose output is the GRU's input (joint features of the transition, such as a
        reward read against a velocity; not the paper's). ``()``: the concatenation is the GRU's
        input, as in the paper
    :param encode_previous_state: the encoder's transition features also embed ``s_{t-1}``
        (an embedding of ``state_embedding`` units), as the reward decoder reads it: the torso's
        velocity over a step is about the mean of the two states' velocities, which ``s_t`` alone
        does not give. Not the paper's (VariBAD's encoder reads
        ``(s_t, a_{t-1}, r_{t-1})``)
    :param decoder_sizes: hidden sizes of every decoder
    :param decode_state: use the transition decoder
    :param decode_reward: use the reward decoder
    :param decode_context: use the context decoder (training only)
    :param change_head: add the change head (see the module docstring)
    :param change_surprise: the change head also reads the transition's surprise under the
        candidate's belief (the module docstring)
    :param decoder_interaction: how the transition and reward decoders combine the step's
        quantities with the latent: ``"additive"`` (the paper's MLP of the concatenation) or
        ``"multiplicative"`` (with a product term, :class:`ConditionalMLP`; not the paper's) or
        ``"separable"`` (a sum of ``decoder_rank`` products of a function of the step and one of the
        latent, :class:`SeparableMLP`; not the paper's)
    :param decoder_rank: the products per output of the ``"separable"`` decoders
    :param session_prior: add the session prior (DynaMITE-RL's, see the module docstring)
    :param decoder_noise: the decoders' Gaussian noise, one of :data:`DECODER_NOISE`: ``"unit"``
        (identity covariance, the paper), ``"learned"`` (a learned log-std per output dimension) or
        ``"heteroscedastic"`` (a log-std head, a function of the decoder's inputs and c) or
        ``"student_t"`` (a learned log-scale and degrees of freedom per output dimension) or
        ``"heteroscedastic_student_t"`` (a log-scale head and learned degrees of freedom per output
        dimension; not the paper's)
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        context_dim: int = 0,
        latent_dim: int = 5,
        state_embedding: int = 32,
        action_embedding: int = 16,
        reward_embedding: int = 16,
        hidden_size: int = 128,
        embedding_layers: Sequence[int] = (),
        decoder_sizes: Sequence[int] = (64, 32),
        decode_state: bool = False,
        decode_reward: bool = True,
        decode_context: bool = True,
        decoder_noise: str = "unit",
        change_head: bool = False,
        session_prior: bool = False,
        change_surprise: bool = False,
        decoder_interaction: str = "additive",
        encoder: str = "gru",
        factor_rank: int = 2,
        change_head_input: str = "encoder_state",
        encode_previous_state: bool = False,
        decoder_rank: int = 16,
    ):
        super().__init__()
        for name, value in (
            ("obs_dim", obs_dim),
            ("action_dim", action_dim),
            ("latent_dim", latent_dim),
            ("hidden_size", hidden_size),
        ):
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}: expected an integer >= 1, got {value!r}")
        embedding_layers = tuple(embedding_layers)
        if not all(isinstance(size, int) and size >= 1 for size in embedding_layers):
            raise ValueError(f"embedding_layers: expected a sequence of integers >= 1, got {embedding_layers!r}")
        if not (decode_state or decode_reward):
            raise ValueError("decode_state, decode_reward: expected at least one transition decoder, got both False")
        if decoder_noise not in DECODER_NOISE:
            raise ValueError(f"decoder_noise: expected one of {list(DECODER_NOISE)}, got {decoder_noise!r}")
        self.decoder_noise = decoder_noise
        if decoder_interaction not in DECODER_INTERACTIONS:
            raise ValueError(f"decoder_interaction: expected one of {list(DECODER_INTERACTIONS)}, got {decoder_interaction!r}")
        self.decoder_interaction = decoder_interaction
        if encoder not in ENCODERS:
            raise ValueError(f"encoder: expected one of {list(ENCODERS)}, got {encoder!r}")
        self.encoder = encoder
        if change_head_input not in CHANGE_HEAD_INPUTS:
            raise ValueError(f"change_head_input: expected one of {list(CHANGE_HEAD_INPUTS)}, got {change_head_input!r}")
        self.change_head_input = change_head_input
        if decoder_interaction == "separable" and (not isinstance(decoder_rank, int) or decoder_rank < 1):
            raise ValueError(f"decoder_rank: expected an integer >= 1, got {decoder_rank!r}")
        self.decoder_rank = decoder_rank
        self.obs_dim, self.action_dim, self.context_dim = obs_dim, action_dim, context_dim
        self.latent_dim, self.hidden_size = latent_dim, hidden_size
        self.state_embed = nn.Sequential(nn.Linear(obs_dim, state_embedding), nn.ReLU())
        self.action_embed = nn.Sequential(nn.Linear(action_dim, action_embedding), nn.ReLU())
        self.reward_embed = nn.Sequential(nn.Linear(1, reward_embedding), nn.ReLU())
        self.encode_previous_state = bool(encode_previous_state)
        self.previous_state_embed = (
            nn.Sequential(nn.Linear(obs_dim, state_embedding), nn.ReLU()) if self.encode_previous_state else None
        )
        previous = state_embedding if self.encode_previous_state else 0
        sizes = (state_embedding + action_embedding + reward_embedding + previous,) + embedding_layers
        self.embedding_layers = embedding_layers
        self.transition_layers = nn.ModuleList(nn.Linear(size_in, size_out) for size_in, size_out in zip(sizes, sizes[1:]))
        if encoder == "gru":
            # one GRU layer: stepped by `advance` online, run over whole segments by `encode_sequences`
            self.gru = nn.GRU(sizes[-1], hidden_size, batch_first=True)
            self.mean_head = nn.Linear(hidden_size, latent_dim)
            self.logvar_head = nn.Linear(hidden_size, latent_dim)
            self.factors: Optional[GaussianFactorEncoder] = None
        else:
            # the reward factor reads the step's embeddings other than the reward's
            reward_input = state_embedding + action_embedding + previous if encoder == "reward_factors" else 0
            self.factors = GaussianFactorEncoder(sizes[-1], latent_dim, factor_rank, reward_input)
            self.hidden_size = self.factors.state_size
        heads = 2 if decoder_noise in _SCALE_HEAD_NOISE else 1  # the mean, then the log-std
        self.state_decoder = (
            self._transition_decoder(obs_dim + action_dim, heads * obs_dim, decoder_sizes) if decode_state else None
        )
        self.reward_decoder = (
            self._transition_decoder(2 * obs_dim + action_dim, heads * 1, decoder_sizes) if decode_reward else None
        )
        use_context = decode_context and context_dim > 0
        self.context_decoder = ConditionalMLP(0, latent_dim, heads * context_dim, decoder_sizes) if use_context else None
        self.decoder_sizes = tuple(decoder_sizes)
        self.change_decoder: Optional[ConditionalMLP] = None
        self.change_surprise = bool(change_surprise)
        if change_head:
            self.add_change_head()
        self.session_prior_decoder = (
            ConditionalMLP(0, 2 * latent_dim, 2 * latent_dim, decoder_sizes) if session_prior else None
        )
        if decoder_noise in ("learned", "student_t"):  # std (scale) about 1 at the start (0.88 after the soft clamp)
            self.state_log_std = nn.Parameter(torch.zeros(obs_dim)) if decode_state else None
            self.reward_log_std = nn.Parameter(torch.zeros(1)) if decode_reward else None
            self.context_log_std = nn.Parameter(torch.zeros(context_dim)) if use_context else None
        if decoder_noise in _STUDENT_T_NOISE:  # log(dof - 2)
            initial = math.log(INITIAL_DOF - 2.0)
            self.state_log_dof = nn.Parameter(torch.full((obs_dim,), initial)) if decode_state else None
            self.reward_log_dof = nn.Parameter(torch.full((1,), initial)) if decode_reward else None
            self.context_log_dof = nn.Parameter(torch.full((context_dim,), initial)) if use_context else None

    def _transition_decoder(self, input_dim: int, output_dim: int, decoder_sizes: Sequence[int]) -> nn.Module:
        """A transition decoder (state or reward) of the model's ``decoder_interaction``."""
        if self.decoder_interaction == "separable":
            return SeparableMLP(input_dim, self.latent_dim, output_dim, decoder_sizes, self.decoder_rank)
        multiplicative = self.decoder_interaction == "multiplicative"
        return ConditionalMLP(input_dim, self.latent_dim, output_dim, decoder_sizes, multiplicative)

    def add_change_head(self) -> ConditionalMLP:
        """Build the change head (module docstring) if the model has none, on the model's device,
        and return it; a trained model gets one this way (:meth:`~sb3_secbad.SeCBADPPO.fit_change_head`)."""
        if self.change_decoder is None:
            # the candidate's encoder state (hidden or belief, log(1 + count)) plays the latent's
            # part: the transition's projection is computed once per environment for all its candidates
            read_size = self.hidden_size if self.change_head_input == "encoder_state" else 2 * self.latent_dim
            state_size = read_size + 1 + int(self.change_surprise)  # (+ the surprise)
            head = ConditionalMLP(2 * self.obs_dim + self.action_dim + 1, state_size, 1, self.decoder_sizes)
            # a change as likely as under the paper's constant hazard, at first
            prior_logit = math.log(INITIAL_CHANGE_PROBABILITY / (1.0 - INITIAL_CHANGE_PROBABILITY))
            nn.init.constant_(head.head[-1].bias, prior_logit)
            self.change_decoder = head.to(self.device)
        return self.change_decoder

    @property
    def device(self) -> torch.device:
        """The device of the model's parameters."""
        return self.state_embed[0].weight.device

    def initial_hidden(self, *batch: int) -> torch.Tensor:
        """Hidden state of a segment with no transition (zeros)."""
        return torch.zeros(*batch, self.hidden_size, device=self.device)

    def embed(
        self, obs: torch.Tensor, action: torch.Tensor, reward: torch.Tensor, prev_obs: Optional[torch.Tensor] = None
    ) -> torch.Tensor:
        """GRU input for the transition that ends in ``obs``: embeddings of ``s_t``, ``a_{t-1}``, ``r_{t-1}``
        (and ``s_{t-1}`` under ``encode_previous_state``), through the ``embedding_layers`` MLP where
        the model has one. Under ``encoder="reward_factors"`` the embeddings other than the reward's
        and the raw reward follow (the reward factor's inputs, :class:`GaussianFactorEncoder`).

        :param obs: ``(*batch, obs_dim)`` the new state s_t
        :param action: ``(*batch, action_dim)`` a_{t-1}
        :param reward: ``(*batch,)`` r_{t-1}
        :param prev_obs: ``(*batch, obs_dim)`` s_{t-1}; needed (only) under ``encode_previous_state``
        """
        inputs = [(obs, self.state_embed), (action, self.action_embed), (reward.unsqueeze(-1), self.reward_embed)]
        if self.previous_state_embed is not None:
            if prev_obs is None:
                raise ValueError("prev_obs: this encoder reads s_{t-1} (encode_previous_state=True), got None")
            inputs.append((prev_obs, self.previous_state_embed))
        # the Sequential modules' Linear and ReLU called directly: the online step embeds one
        # transition per env per step, where module-call overhead is a third of the cost
        parts = [torch.relu(nn.functional.linear(x, embedding[0].weight, embedding[0].bias)) for x, embedding in inputs]
        joint = torch.cat(parts, dim=-1)
        for layer in self.transition_layers:
            joint = torch.relu(nn.functional.linear(joint, layer.weight, layer.bias))
        if self.factors is not None and self.factors.reward_factor is not None:
            return torch.cat([joint, parts[0], parts[1], *parts[3:], reward.unsqueeze(-1)], dim=-1)
        return joint

    def advance(self, hidden: torch.Tensor, gru_input: torch.Tensor) -> torch.Tensor:
        """One step of :attr:`gru` for any batch shape, with ``gru_input`` broadcast over ``hidden``.

        The candidates of one environment share their input, so its projection is computed once
        per environment instead of once per candidate (a third of the GRU's cost); otherwise this is
        the update of ``nn.GRU`` / ``nn.GRUCell`` (gates r, z, n).

        :param hidden: ``(*batch, H)``
        :param gru_input: broadcastable to ``(*batch, E)``
        """
        if self.factors is not None:  # the factor's state adds the transition's factor
            return hidden + self.factors.increment(gru_input)
        from_input = nn.functional.linear(gru_input, self.gru.weight_ih_l0, self.gru.bias_ih_l0)
        from_hidden = nn.functional.linear(hidden, self.gru.weight_hh_l0, self.gru.bias_hh_l0)
        size = self.hidden_size
        if torch.is_grad_enabled():
            input_r, input_z, input_n = from_input.chunk(3, dim=-1)
            hidden_r, hidden_z, hidden_n = from_hidden.chunk(3, dim=-1)
            reset = torch.sigmoid(input_r + hidden_r)
            update = torch.sigmoid(input_z + hidden_z)
            candidate = torch.tanh(input_n + reset * hidden_n)
            return candidate + update * (hidden - candidate)
        # inference: the same update in place on the (n, C + 1, 3H) gate tensor (2x faster on CPU)
        gates = from_hidden[..., : 2 * size].add_(from_input[..., : 2 * size]).sigmoid_()
        reset, update = gates[..., :size], gates[..., size:]
        candidate = from_hidden[..., 2 * size :].mul_(reset).add_(from_input[..., 2 * size :]).tanh_()
        return hidden.sub(candidate).mul_(update).add_(candidate)

    def encode_sequences(self, gru_input: torch.Tensor) -> torch.Tensor:
        """Run the GRU from the initial state over padded sequences ``(N, L, E)``; returns ``(N, L, H)``
        (outputs past a sequence's end are to be ignored: the GRU is causal)."""
        if self.factors is not None:
            return torch.cumsum(self.factors.increment(gru_input), dim=1)
        output, _ = self.gru(gru_input)
        return output

    def latent_params(self, hidden: torch.Tensor, count: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """Mean and log-variance of q(c | the ``count`` transitions encoded in ``hidden``); N(0, I) where ``count`` is 0.
        The log-variance is soft-clamped to :data:`LOGVAR_BOUNDS`.

        :param hidden: ``(*batch, H)``
        :param count: ``(*batch,)`` number of transitions of the segment
        """
        encoded = (count > 0).unsqueeze(-1)
        if self.factors is not None:
            mean, variance = self.factors.posterior(hidden)
            raw_logvar = torch.log(variance)
        else:
            mean, raw_logvar = self.mean_head(hidden), self.logvar_head(hidden)
        mean = torch.where(encoded, mean, 0.0)
        logvar = torch.where(encoded, soft_clamp(raw_logvar, *LOGVAR_BOUNDS), 0.0)
        return mean, logvar

    def session_prior(self, mean: torch.Tensor, logvar: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """Mean and log-variance (soft-clamped to :data:`LOGVAR_BOUNDS`) of the prior of a session
        that follows a session whose final belief is ``N(mean, e^logvar)``.

        :param mean: ``(*batch, latent_dim)``
        :param logvar: ``(*batch, latent_dim)``
        """
        decoder = self._require(self.session_prior_decoder, "session_prior")
        prior_mean, prior_logvar = decoder(None, torch.cat([mean, logvar], dim=-1)).chunk(2, dim=-1)
        return prior_mean, soft_clamp(prior_logvar, *LOGVAR_BOUNDS)

    @staticmethod
    def _broadcast(target: torch.Tensor, extra: int) -> torch.Tensor:
        """``target (*batch, k)`` as ``(*batch, 1 x extra, k)``, against latents with ``extra`` more axes."""
        return target.reshape(target.shape[:-1] + (1,) * extra + target.shape[-1:])

    def _require(self, decoder: Optional[nn.Module], name: str) -> nn.Module:
        if decoder is None:
            raise ValueError(f"{name}: this model has no {name.split('_')[0]} decoder")
        return decoder

    def _noise(
        self, name: str, output: torch.Tensor, noise_scale: Optional[torch.Tensor] = None
    ) -> Tuple[torch.Tensor, Optional[torch.Tensor], Optional[torch.Tensor]]:
        """A decoder's output as its noise model's location, log-std (log-scale for Student-t;
        ``None``: unit noise) and degrees of freedom (``None``: Gaussian).

        :param name: ``"state"``, ``"reward"`` or ``"context"``
        :param output: the decoder's output (mean, then the log-std head when heteroscedastic)
        :param noise_scale: ``(batch[0],)`` positive factors on the std (the scale), one per
            leading batch row (:meth:`transition_log_likelihood`); ``None``: the noise as learned
        """
        dof = None
        if self.decoder_noise == "unit":
            mean, log_std = output, None
        elif self.decoder_noise in _SCALE_HEAD_NOISE:
            mean, raw_log_std = output.chunk(2, dim=-1)
            log_std = soft_clamp(raw_log_std, *LOG_STD_BOUNDS)
        else:
            mean, log_std = output, soft_clamp(getattr(self, f"{name}_log_std"), *LOG_STD_BOUNDS)
        if self.decoder_noise in _STUDENT_T_NOISE:
            dof = 2.0 + torch.exp(soft_clamp(getattr(self, f"{name}_log_dof"), *LOG_DOF_BOUNDS))
        if noise_scale is not None:
            log_factor = torch.log(noise_scale).reshape((-1,) + (1,) * (mean.ndim - 1))
            log_std = log_factor if log_std is None else log_std + log_factor
        return mean, log_std, dof

    @staticmethod
    def _log_likelihood(
        target: torch.Tensor, mean: torch.Tensor, log_std: Optional[torch.Tensor], dof: Optional[torch.Tensor]
    ) -> torch.Tensor:
        """The noise model's log-likelihood of ``target``, summed over the last dimension."""
        if dof is None:
            return gaussian_log_likelihood(target, mean, log_std)
        return student_t_log_likelihood(target, mean, log_std, dof)

    def _reward_noise(
        self,
        caller: str,
        prev_obs: torch.Tensor,
        action: torch.Tensor,
        obs: torch.Tensor,
        latent: torch.Tensor,
        noise_scale: Optional[torch.Tensor] = None,
    ) -> Tuple[torch.Tensor, Optional[torch.Tensor], Optional[torch.Tensor]]:
        """The reward decoder's :meth:`_noise` (location, log-std or log-scale, dof), ``(*batch, *extra, 1)`` each.

        :param caller: the public method's name, for the error without a reward decoder
        """
        decoder = self._require(self.reward_decoder, caller)
        return self._noise("reward", decoder(torch.cat([prev_obs, action, obs], dim=-1), latent), noise_scale)

    def reward_distribution(
        self, prev_obs: torch.Tensor, action: torch.Tensor, obs: torch.Tensor, latent: torch.Tensor
    ) -> Distribution:
        """The reward decoder's predictive over r_{t-1} given ``(s_{t-1}, a_{t-1}, s_t, c)``: a
        ``Normal`` (std 1 under unit noise) or, with Student-t noise, a ``StudentT``.

        :param prev_obs: ``(*batch, obs_dim)``
        :param action: ``(*batch, action_dim)``
        :param obs: ``(*batch, obs_dim)``
        :param latent: ``(*batch, *extra, latent_dim)``
        :return: a distribution of batch shape ``(*batch, *extra)``
        """
        mean, log_std, dof = self._reward_noise("reward_distribution", prev_obs, action, obs, latent)
        scale = torch.ones_like(mean) if log_std is None else torch.exp(log_std).expand_as(mean)
        if dof is None:
            return Normal(mean.squeeze(-1), scale.squeeze(-1))
        return StudentT(dof.expand_as(mean).squeeze(-1), mean.squeeze(-1), scale.squeeze(-1))

    def reward_mean(
        self, prev_obs: torch.Tensor, action: torch.Tensor, obs: torch.Tensor, latent: torch.Tensor
    ) -> torch.Tensor:
        """The reward decoder's mean of r_{t-1} given ``(s_{t-1}, a_{t-1}, s_t, c)``; shapes as
        :meth:`reward_distribution`."""
        return self._reward_noise("reward_mean", prev_obs, action, obs, latent)[0].squeeze(-1)

    def reward_log_likelihood(
        self,
        prev_obs: torch.Tensor,
        action: torch.Tensor,
        reward: torch.Tensor,
        obs: torch.Tensor,
        latent: torch.Tensor,
        noise_scale: Optional[torch.Tensor] = None,
    ) -> torch.Tensor:
        """``log p(r_{t-1} | s_{t-1}, a_{t-1}, s_t, c)``; arguments and shapes as :meth:`transition_log_likelihood`."""
        mean, log_std, dof = self._reward_noise("reward_log_likelihood", prev_obs, action, obs, latent, noise_scale)
        return self._log_likelihood(self._broadcast(reward.unsqueeze(-1), latent.ndim - prev_obs.ndim), mean, log_std, dof)

    def state_log_likelihood(
        self,
        prev_obs: torch.Tensor,
        action: torch.Tensor,
        obs: torch.Tensor,
        latent: torch.Tensor,
        noise_scale: Optional[torch.Tensor] = None,
    ) -> torch.Tensor:
        """``log p(s_t | s_{t-1}, a_{t-1}, c)``; arguments and shapes as :meth:`transition_log_likelihood`."""
        decoder = self._require(self.state_decoder, "state_log_likelihood")
        mean, log_std, dof = self._noise("state", decoder(torch.cat([prev_obs, action], dim=-1), latent), noise_scale)
        return self._log_likelihood(self._broadcast(obs, latent.ndim - prev_obs.ndim), mean, log_std, dof)

    def transition_log_likelihood(
        self,
        prev_obs: torch.Tensor,
        action: torch.Tensor,
        reward: torch.Tensor,
        obs: torch.Tensor,
        latent: torch.Tensor,
        noise_scale: Optional[torch.Tensor] = None,
    ) -> torch.Tensor:
        """``log p(s_t, r_{t-1} | s_{t-1}, a_{t-1}, c)`` under the enabled decoders (the sum of
        :meth:`reward_log_likelihood` and :meth:`state_log_likelihood`).

        :param prev_obs: ``(*batch, obs_dim)``
        :param action: ``(*batch, action_dim)``
        :param reward: ``(*batch,)``
        :param obs: ``(*batch, obs_dim)``
        :param latent: ``(*batch, *extra, latent_dim)``
        :param noise_scale: ``(batch[0],)`` positive factors on every decoder's std (Student-t:
            its scale), one per leading batch row (the estimator's environments); ``None``: the
            noise as trained
        :return: ``(*batch, *extra)``
        """
        total = 0.0
        if self.reward_decoder is not None:
            total = total + self.reward_log_likelihood(prev_obs, action, reward, obs, latent, noise_scale)
        if self.state_decoder is not None:
            total = total + self.state_log_likelihood(prev_obs, action, obs, latent, noise_scale)
        return total

    def change_logit(
        self,
        prev_obs: torch.Tensor,
        action: torch.Tensor,
        reward: torch.Tensor,
        obs: torch.Tensor,
        hidden: torch.Tensor,
        count: torch.Tensor,
    ) -> torch.Tensor:
        """The change head's logit that the transition ``(s_{t-1}, a_{t-1}, r_{t-1}, s_t)`` starts a
        new segment, given the encoder state of the segment it would otherwise continue.

        :param prev_obs: ``(*batch, obs_dim)``
        :param action: ``(*batch, action_dim)``
        :param reward: ``(*batch,)``
        :param obs: ``(*batch, obs_dim)``
        :param hidden: ``(*batch, *extra, H)`` the candidate segments' encoder states (extra: candidates)
        :param count: ``(*batch, *extra)`` their numbers of transitions
        :return: ``(*batch, *extra)``
        """
        decoder = self._require(self.change_decoder, "change_logit")
        inputs = torch.cat([prev_obs, action, reward.unsqueeze(-1), obs], dim=-1)
        belief = self.latent_params(hidden, count) if self.change_head_input == "belief" or self.change_surprise else None
        read = [hidden] if self.change_head_input == "encoder_state" else list(belief)
        state = read + [torch.log1p(count).unsqueeze(-1)]
        if self.change_surprise:
            state.append(self.transition_surprise(prev_obs, action, reward, obs, belief[0]))
        return decoder(inputs, torch.cat(state, dim=-1)).squeeze(-1)

    def transition_surprise(
        self, prev_obs: torch.Tensor, action: torch.Tensor, reward: torch.Tensor, obs: torch.Tensor, mean: torch.Tensor
    ) -> torch.Tensor:
        """The change head's surprise feature: ``asinh(log p(e_t | mean) - log p(e_t | 0))``, the
        decoders' log-likelihood of the transition at a belief's mean against the prior's, computed
        without gradient (a feature of the decoders, not a way to train them).

        :param mean: ``(*batch, *extra, latent_dim)`` the candidates' belief means
        :return: ``(*batch, *extra, 1)``
        """
        with torch.no_grad():
            at_mean = self.transition_log_likelihood(prev_obs, action, reward, obs, mean)
            # the prior's mean is the same for every candidate: one latent per transition, broadcast
            extra = (1,) * (mean.ndim - prev_obs.ndim)
            prior = mean.new_zeros(prev_obs.shape[:-1] + extra + mean.shape[-1:])
            at_prior = self.transition_log_likelihood(prev_obs, action, reward, obs, prior)
            return torch.asinh(at_mean - at_prior).unsqueeze(-1)

    def context_log_likelihood(self, context: torch.Tensor, latent: torch.Tensor) -> torch.Tensor:
        """``log p(x_t | c)``; ``context (*batch, context_dim)``, ``latent (*batch, *extra, latent_dim)``."""
        if self.context_decoder is None:
            raise ValueError(
                "context_log_likelihood: this model has no context decoder (context_dim=0 or decode_context=False)"
            )
        target = self._broadcast(context, latent.ndim - context.ndim)
        mean, log_std, dof = self._noise("context", self.context_decoder(None, latent))
        return self._log_likelihood(target, mean, log_std, dof)
