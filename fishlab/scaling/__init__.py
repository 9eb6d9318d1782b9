"""The scaling functions ``K_fx, K_fy, K_m`` of the averaged model (10), identified against the plant.

The paper scales the cycle-averaged fin forces (11)-(13) by functions of the fin-beat parameters
and identifies them with an NMPC search followed by a nonlinear regression (end of section IV-A);
it prints none. Here the same two steps are done with a method that needs no optimiser:

1. **Steady states.** For a grid of fin-beat pairs (both fins share ``zeta``, as a
   :class:`fishlab.control.common.FinCommand` does), the plant (eq. 7, blade-element fins) is
   simulated from rest, one beat at a time, until the body velocity at the start of a beat changes
   by less than a tolerance from one beat to the next (its periodic steady state); the body
   velocity averaged over that last beat is ``v_bar`` (:func:`steady_state`).

2. **Equilibrium condition.** The averaged model's steady state is a constant velocity, where
   (10) reads ``f(v_bar) + sum_fins K(p_fin) * fbar(p_fin) = 0`` component by component
   (``f = (f1, f2, f3)`` of eq. 8, ``fbar`` of eq. 11-13 with the left fin mirrored). Requiring the
   averaged model's equilibrium to *be* the plant's cycle-averaged velocity makes the scaling
   values a linear problem: for a single active fin ``K = -f(v_bar) / fbar`` directly
   (:func:`point_factors`); for two active fins the same equation holds with one ``K`` per fin.
   This replaces the paper's NMPC: for constant fin patterns the NMPC's optimal steady state is
   exactly this equilibrium, which we can write down in closed form.

3. **Regression.** Each ``K`` is a low-order polynomial of the fin's own ``x = gamma_A /
   gamma_A,max`` and ``s = ln(zeta) / ln(zeta_max)`` (:data:`FEATURES`). Because the equilibrium
   condition is linear in the coefficients, all runs (single fin, both fins equal, both fins
   unequal) enter one weighted linear least-squares problem per component. Row ``i`` is divided by
   ``max(|fbar_i|, floor)``: for a single-fin run that makes the residual the error in ``K`` itself;
   near ``zeta = 1`` (where ``fbar`` has the factor ``zeta^2 - 1`` and ``K`` is ill-conditioned)
   the floor keeps the run from dominating, so it is fitted in absolute (acceleration) terms.

The result is stored with its provenance in ``data/scaling.toml``; :func:`default_scaling` loads it
as fitted. What the controllers use (the simulator and the live session by default) is
:func:`controller_scaling`: the identified functions whose held-out R^2 reaches
``[controller_scaling] min_heldout_r2`` of ``data/experiment.toml``, the printed form (K = 1) for the
others (on Table I's file ``K_m``, whose fit explains none of the held-out runs). Regenerate it with
``python -m fishlab.scaling --write`` (deterministic; ``--check`` compares a fresh identification
with the committed file).

Labelled robot variants beyond the paper (:data:`VARIANTS`, e.g. ``slender_body_yaw``:
:meth:`fishlab.params.RobotParams.with_slender_body_yaw_inertia`) are identified the same way into
their own file, ``python -m fishlab.scaling --write --variant slender_body_yaw`` ->
``data/scaling_slender_body_yaw.toml`` (:func:`variant_scaling_file`), whose provenance names the
variant; load it with :func:`load_scaling`. :func:`default_scaling` is always the paper's robot.

Your own robot: ``python -m fishlab.scaling --write --robot my_robot.toml --out my_scaling.toml``
identifies the scaling of a robot file laid out like ``data/robot.toml`` into a file of your
choice (``--quick``: the coarse grids). The shipped ``data/scaling*.toml`` are written only by
``--write`` without ``--robot``/``--out``; no output path may lie in the data folder.

What the modules hold:

* :mod:`.steady` — identification grids (:class:`ScalingGrid`) and the plant's periodic steady
  states (:func:`steady_state`, :func:`beat_average`);
* :mod:`.fit` — point values, features, the regression, :class:`IdentifiedScaling`, evaluation
  and validation;
* :mod:`.store` — the ``data/scaling*.toml`` files: :func:`scaling_toml`, :func:`write_scaling`,
  :func:`load_scaling`, :func:`default_scaling`, :func:`controller_scaling`, :data:`VARIANTS`,
  :func:`variant_scaling_file`;
* :mod:`.choice` — which robot and scaling fishlab runs (:func:`choose_robot`: the arguments, else
  ``FISHLAB_ROBOT`` / ``FISHLAB_SCALING``, else Table I), and the check that a scaling file was
  identified for the robot file it is used with (:func:`check_scaling_robot`);
* :mod:`.cli` — ``fishlab scaling`` (also ``python -m fishlab.scaling``).

May import: the core (:mod:`fishlab.params`, :mod:`fishlab.fins`, :mod:`fishlab.model`,
:mod:`fishlab.config`).
"""

from fishlab.scaling import choice, fit, steady, store
from fishlab.scaling.choice import *  # noqa: F403
from fishlab.scaling.fit import *  # noqa: F403
from fishlab.scaling.steady import *  # noqa: F403
from fishlab.scaling.store import *  # noqa: F403

__all__ = [*steady.__all__, *fit.__all__, *store.__all__, *choice.__all__]
