"""ForceGrip evaluation: Table 2 metrics (ESR, PR, FR), Pearson r and can-squeeze reduction, plots."""

from forcegrip_rl.eval.metrics import (
    PAPER_CAN_SQUEEZE_R,
    PAPER_TABLE2,
    can_squeeze_points,
    episode_index,
    episode_success_ratio,
    finished_mask,
    mean_over_finished,
    pearson_r,
    step_in_episode,
    table2_metrics,
)

__all__ = [
    "PAPER_CAN_SQUEEZE_R",
    "PAPER_TABLE2",
    "can_squeeze_points",
    "episode_index",
    "episode_success_ratio",
    "finished_mask",
    "mean_over_finished",
    "pearson_r",
    "step_in_episode",
    "table2_metrics",
]
