"""What :class:`~sb3_secbad.ppo.secbad_ppo.SeCBADPPO` derives from its options and the env at
set-up, in one object saved with the model (so that loading needs no env, and an env with other
segments does not change the trained prior)."""

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class ResolvedSettings:
    """The settings :class:`~sb3_secbad.ppo.secbad_ppo.SeCBADPPO` resolves at set-up; the policy's
    belief settings (``belief_policy_kwargs``) are made from these and the algorithm's options.

    :param segment_hazard: the hazard of ``hazard`` (for ``"env"`` and ``"empirical"``, read from the
        env once): the prior of the rollouts' and the ELBO's segment posteriors
    :param trajectory_segment_hazard: the trajectory posterior's prior, derived from
        ``trajectory_hazard`` and ``segment_hazard``
    :param trajectory_hazard: the ``trajectory_hazard`` setting ``trajectory_segment_hazard`` was
        derived from (a load with another setting derives it again)
    :param context_dim: the size of ``info["context"]`` (0 when the env gives none)
    """

    segment_hazard: Any
    trajectory_segment_hazard: Any
    trajectory_hazard: Any
    context_dim: int
