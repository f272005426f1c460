"""The private parts of Newton's ``SolverMuJoCo`` that the simulator relies on, in one place.

Written against Newton 1.8.0 (MuJoCo Warp 3.17). Newton has no public API yet for two things the
simulator does on every reset and release, so it reaches into the solver here and nowhere else:

- the weld equality that ``kinematic_switchable_roots`` builds for a kinematic root body (the
  object is held by switching that weld per world, with no model notification);
- pushing changed body masses and inertias into MuJoCo Warp without Newton's full constant
  recomputation (``notify_model_changed`` with inertial flags runs ``set_const``: hundreds of kernel
  launches per reset).

If a Newton upgrade renames these, :func:`check_solver` fails at construction with one line that names
what is missing, instead of an ``AttributeError`` deep inside a reset. The public attributes the
simulator also uses (``mjw_model``, ``mjw_data``, ``observables``, ``notify_model_changed``) are not
wrapped.
"""

from __future__ import annotations

import newton
import numpy as np

__all__ = ["NEWTON_VERSION", "check_solver", "push_inertial_properties", "root_weld_equality"]

NEWTON_VERSION = "1.8.0"
"""The Newton release these private calls were written and tested against."""

_PRIVATE = (
    "_kinematic_weld_body",
    "_kinematic_weld_eq",
    "_update_model_inertial_properties",
    "_invalidate_contact_fast_path",
)


def check_solver(solver) -> None:
    """Raise a one-line RuntimeError if ``solver`` lacks a private member this module uses."""
    missing = [name for name in _PRIVATE if not hasattr(solver, name)]
    if missing:
        raise RuntimeError(
            f"newton {getattr(newton, '__version__', '?')}: SolverMuJoCo has no {', '.join(missing)} "
            f"(forcegrip_rl.sim.newton_adapter was written against newton {NEWTON_VERSION})"
        )


def root_weld_equality(solver, body: int) -> int:
    """Index (per world) of the MuJoCo weld equality that ``SolverMuJoCo`` built for the kinematic
    root ``body`` (Newton body index in world 0); needs ``kinematic_switchable_roots``."""
    welds = solver._kinematic_weld_body
    if welds is None or not np.any(welds[0] == body):
        raise RuntimeError(f"SolverMuJoCo built no weld for root body {body} (needs kinematic_switchable_roots)")
    return int(solver._kinematic_weld_eq.numpy()[int(np.flatnonzero(welds[0] == body)[0])])


def push_inertial_properties(solver) -> None:
    """Copy the Newton model's body masses and inertias into MuJoCo Warp's model (two kernels) and
    drop the contact fast path's cached weights, without recomputing MuJoCo's qpos0 constants."""
    solver._update_model_inertial_properties()
    solver._invalidate_contact_fast_path()
