"""Evaluation metrics of ForceGrip (paper, Table 2 and the can-squeeze study), as pure functions.

Inputs are rollout tensors shaped (N, T) or (N, T, 1): N environments, T consecutive decisions,
entry [n, t] describing the transition taken at decision t (TorchRL's ``("next", ...)`` entries).
``done[n, t]`` marks the last decision of an episode. An episode *finishes* inside the window when
its last decision does; evaluation rollouts start from a reset of every env, so finished episodes
are then complete episodes.

- ESR (episode success ratio): fraction of finished episodes that reached the time limit without
  early termination (the paper does not define it; this is the spec's reading).
- PR / FR: mean proximity / force reward per decision over all decisions of the finished episodes.
- ``max_episodes`` keeps only the first k finished episodes of every env (an int, or an (N, 1)
  tensor of per-env counts): a fixed count per env does not over-sample short (failed) episodes
  the way "stop after K episodes in total" would.
"""

from __future__ import annotations

import math

import torch

__all__ = [
    "PAPER_CAN_SQUEEZE_R",
    "PAPER_TABLE2",
    "can_squeeze_points",
    "counted_episode_ends",
    "episode_index",
    "episode_success_ratio",
    "finished_mask",
    "mean_over_finished",
    "pearson_r",
    "step_in_episode",
    "table2_metrics",
]

PAPER_TABLE2: dict[str, dict[str, float]] = {
    "C1": {"esr": 0.8130, "pr": 0.635, "fr": 0.607},
    "C2": {"esr": 0.7396, "pr": 0.601, "fr": 0.594},
    "C3": {"esr": 0.7433, "pr": 0.595, "fr": 0.601},
    "C4": {"esr": 0.7533, "pr": 0.589, "fr": 0.123},
    "C5": {"esr": 0.7706, "pr": 0.605, "fr": 0.120},
    "C6": {"esr": 0.7938, "pr": 0.607, "fr": 0.126},
    "PR-off": {"esr": 0.4326, "pr": 0.014, "fr": 0.133},
    "EL-off": {"esr": 0.8344, "pr": 0.657, "fr": 0.460},
}
"""Paper Table 2 (100,000 episodes each); ESR as a fraction."""
PAPER_CAN_SQUEEZE_R = {"ForceGrip": 0.884, "VR-HandNet": 0.073}
"""Pearson r of trigger vs measured grip force in the paper's can-squeeze study."""


def _nt(x: torch.Tensor) -> torch.Tensor:
    """(N, T, 1) -> (N, T); (N, T) unchanged."""
    if x.dim() == 3 and x.shape[-1] == 1:
        x = x.squeeze(-1)
    if x.dim() != 2:
        raise ValueError(f"expected an (N, T) or (N, T, 1) rollout tensor, got shape {tuple(x.shape)}")
    return x


def episode_index(done: torch.Tensor) -> torch.Tensor:
    """(N, T) long: how many episodes of that env ended before decision t (0 for the first)."""
    d = _nt(done).long()
    return d.cumsum(1) - d


def step_in_episode(done: torch.Tensor) -> torch.Tensor:
    """(N, T) long: decision index inside its episode (0 at an episode's first decision).

    Assumes the window starts at an episode start (as evaluation rollouts do).
    """
    d = _nt(done)
    t = torch.arange(d.shape[1], device=d.device).expand_as(d)
    start_next = torch.zeros_like(t)
    start_next[:, 1:] = torch.where(d[:, :-1], t[:, 1:], 0)
    return t - start_next.cummax(1).values


def finished_mask(done: torch.Tensor, max_episodes: int | torch.Tensor | None = None) -> torch.Tensor:
    """(N, T) bool: decisions that belong to an episode finishing inside the window
    (and, with ``max_episodes``, to one of the first ``max_episodes`` of its env)."""
    d = _nt(done)
    idx = episode_index(d)
    keep = idx < d.long().sum(1, keepdim=True)
    if max_episodes is not None:
        keep &= idx < max_episodes
    return keep


def counted_episode_ends(done: torch.Tensor, max_episodes: int | torch.Tensor | None = None) -> torch.Tensor:
    """(N, T) bool: the last decision of every finished episode that counts (see ``max_episodes``)."""
    d = _nt(done).bool()
    return d & finished_mask(d, max_episodes)


def episode_success_ratio(
    done: torch.Tensor, terminated: torch.Tensor, max_episodes: int | torch.Tensor | None = None
) -> float:
    """ESR in [0, 1]: finished episodes that ended by time limit / finished episodes (NaN if none)."""
    ends, term = counted_episode_ends(done, max_episodes), _nt(terminated).bool()
    n = int(ends.sum())
    return float((ends & ~term).sum()) / n if n else math.nan


def mean_over_finished(
    values: torch.Tensor, done: torch.Tensor, max_episodes: int | torch.Tensor | None = None
) -> float:
    """Mean of ``values`` over every decision of the finished episodes (NaN if none)."""
    mask = finished_mask(done, max_episodes)
    n = int(mask.sum())
    return float(_nt(values)[mask].double().sum()) / n if n else math.nan


def table2_metrics(
    force_reward: torch.Tensor,
    proximity_reward: torch.Tensor,
    done: torch.Tensor,
    terminated: torch.Tensor,
    max_episodes: int | torch.Tensor | None = None,
) -> dict[str, float]:
    """Table 2's ESR, PR and FR plus the episode and decision counts they were computed on."""
    mask = finished_mask(done, max_episodes)
    return {
        "esr": episode_success_ratio(done, terminated, max_episodes),
        "pr": mean_over_finished(proximity_reward, done, max_episodes),
        "fr": mean_over_finished(force_reward, done, max_episodes),
        "episodes": int(counted_episode_ends(done, max_episodes).sum()),
        "decisions": int(mask.sum()),
    }


def pearson_r(x: torch.Tensor, y: torch.Tensor) -> float:
    """Pearson correlation of two equally long 1-D samples (NaN if either is constant)."""
    x, y = x.reshape(-1).double(), y.reshape(-1).double()
    if x.numel() != y.numel() or x.numel() < 2:
        raise ValueError(f"pearson_r needs two samples of equal length >= 2, got {x.numel()} and {y.numel()}")
    dx, dy = x - x.mean(), y - y.mean()
    denom = (dx.square().sum() * dy.square().sum()).sqrt()
    return float((dx * dy).sum() / denom) if denom > 0 else math.nan


def can_squeeze_points(
    trigger: torch.Tensor,
    grip_kgf: torch.Tensor,
    done: torch.Tensor,
    settle_steps: int = 30,
    max_episodes: int | torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Reduce a can-squeeze rollout to one (trigger, grip force) point per finished episode.

    Each point averages the decisions from ``settle_steps`` on (default 30 = 1 s: the 0.5 s
    kinematic hold plus 0.5 s to settle) to the episode's end. Episodes shorter than that give no
    point.

    Args:
        trigger: (N, T[, 1]) trigger value u in [0, 1] at each decision.
        grip_kgf: (N, T[, 1]) measured total grip force [kgf].
        done: (N, T[, 1]) episode-end flags; the window must start at an episode start.
        settle_steps: decisions skipped at the start of every episode.
        max_episodes: keep only the first k finished episodes of every env.

    Returns:
        ``(u, grip)``: two 1-D tensors, mean trigger in [0, 1] and mean grip force [kgf].
    """
    d = _nt(done)
    use = finished_mask(d, max_episodes) & (step_in_episode(d) >= settle_steps)
    episode = episode_index(d) + d.shape[1] * torch.arange(d.shape[0], device=d.device).unsqueeze(1)
    ids, inverse = torch.unique(episode[use], return_inverse=True)
    count = torch.zeros(len(ids), dtype=torch.float64, device=d.device).index_add_(
        0, inverse, torch.ones_like(inverse, dtype=torch.float64)
    )

    def mean(x: torch.Tensor) -> torch.Tensor:
        total = torch.zeros(len(ids), dtype=torch.float64, device=d.device)
        return (total.index_add_(0, inverse, _nt(x)[use].double()) / count).float()

    return mean(trigger), mean(grip_kgf)
