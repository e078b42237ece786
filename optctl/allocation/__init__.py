r"""Force allocation for redundantly actuated parallel manipulators.

A platform with :math:`n` actuators and :math:`k` task DOF (the HPM-2AR shaking
table of seed 002(b): :math:`n = 8`, :math:`k = 6`) obeys

.. math::

    M(q)\,\ddot q + C\,\dot q + G = J(q)^T f, \qquad
    \dot l = J(q)\,\dot q,

with :math:`J \in \mathbb{R}^{n\times k}` the actuator (leg) Jacobian and
:math:`f \in \mathbb{R}^n` the actuator forces.  Any wrench :math:`F = J^T f`
is produced by a :math:`(n-k)`-dimensional family of force vectors (seed 002,
section III, restated in ``shared/docs/seed-equations.md`` 002(b)):

.. math::

    f = (J^T)^{+} F + \bigl[I - (J^T)^{+} J^T\bigr]\lambda
      = (J^T)^{+} F + E\,\xi, \qquad
    E = \operatorname{null}(J^T) \in \mathbb{R}^{n\times(n-k)},\quad
    F_r = E^T f .

:math:`F_r` is the *internal* (redundant-DOF) force: it squeezes the platform
without moving it.  This module provides

* :func:`track_null_basis` / :class:`NullSpaceTracker` / :func:`null_basis_function`:
  an orthonormal basis :math:`E` of :math:`\operatorname{null}(J^T)` that is
  *continuous* along a trajectory.  An SVD basis of a repeated (zero) singular
  value is arbitrary up to an orthogonal transform and can flip and rotate
  between samples, which would wreck an integral loop on :math:`E^T f`.  Given an
  anchor basis :math:`E_a` (the previous sample, or a fixed reference),

  .. math::

      E = \underset{E^T E = I,\; J^T E = 0}{\arg\min}\ \lVert E - E_a \rVert_F
        = M\,(M^T M)^{-1/2}, \qquad M = P_N E_a,\quad
        P_N = I - J (J^T J)^{-1} J^T,

  the polar (Löwdin) factor of the projected anchor.  Tracking the previous sample
  is, as the period goes to zero, parallel transport of the basis
  (:math:`E^T \dot E = 0`): continuous with :math:`\lVert E_k - E_{k-1}\rVert =
  O(\Delta t)` but not necessarily periodic along a periodic motion (holonomy).
  Projecting a *fixed* reference instead (``mode="reference"``) is a pure function
  of :math:`J` (periodic), valid while :math:`\sigma_{\min}(N^T E_{\rm ref})` stays
  away from zero.  Measured on the HPM-2AR-like layout of ``optctl.bench.alloc``:
  a 1 s closed loop (±0.2 m in x/y, ±0.08 rad roll/yaw) rotates the tracked basis
  by 5.6e-4 per loop (linear growth), while the reference alignment stays above
  0.98 over the whole ±0.28 m / ±0.18 m / ±0.1 rad workspace -- so for an integral
  loop on :math:`E^T f` (seed 002(b)) prefer ``mode="reference"`` with the
  home-pose basis; use ``"track"`` when the null space turns far from any fixed
  reference.
* :func:`pinv_allocation` / :func:`analytic_allocation_function`: the closed-form
  (weighted) minimum-norm allocation

  .. math::

      f = \lambda + W_2^{-1} J\,(J^T W_2^{-1} J)^{-1} (F - J^T \lambda),
      \qquad W_2 = W^T W,

  which for :math:`W = I` is exactly :math:`(J^T)^+ F + [I - (J^T)^+ J^T]\lambda`.
* :class:`QPAllocator`: the bounded allocation

  .. math::

      \min_f\ \tfrac12 \lVert W (f - f_{\rm ref})\rVert^2
              + \rho\, \lVert E^T f - F_{r,\rm ref}\rVert^2
      \quad\text{s.t.}\quad J^T f = F,\quad
      \underline f \le f \le \overline f,\quad
      \lvert f - f_{\rm prev}\rvert \le \Delta f_{\max},

  built once (fixed sparsity) and updated each step, solved by a selectable
  backend (``"daqp"`` native, the default -- fastest measured here, see
  ``optctl bench alloc``; ``"quadprog"`` native; ``"osqp"`` native with one
  ``osqp.OSQP`` set up once, updated and warm-started; ``"qpsolvers:<name>"`` for
  any solver installed for qpsolvers).  When :math:`E` is not given the penalty
  uses the basis-free projector, :math:`\lVert E^T f\rVert^2 = f^T P_N f`.
  An infeasible demand (or any solver failure) returns the bounded saturated
  least-squares allocation

  .. math::

      \min_{\underline f \le f \le \overline f}\ \tfrac12 \lVert S (J^T f - F)\rVert^2
      + \tfrac{\varepsilon}{2}\bigl(\lVert W(f - f_{\rm ref})\rVert^2
      + 2\rho\,\lVert E^T f - F_{r,\rm ref}\rVert^2\bigr)

  solved by a bounded-iteration primal active-set method (:func:`box_qp`) with
  ``Status.FALLBACK``; solver failures are data, never exceptions.  A failed
  actuator (:meth:`QPAllocator.set_failed` or the ``healthy`` mask) has its bounds
  set to zero; the remaining :math:`n-1` columns of :math:`J^T` must keep rank
  :math:`k` for the wrench to stay reachable (reported as ``controllable``).
* :func:`null_space_qp` / :func:`null_space_qp_function`: the same QP solved
  exactly by closed-form enumeration in the null space (numpy backend ``"enum"``;
  a code-generable ``casadi.Function`` for laws).
* :func:`force_bounds`: actuator force limits from supply/return pressure and
  piston areas (single-rod and symmetric cylinders).

All forces are in N, moments in N·m, pressures in Pa, areas in m².

Examples
--------
The shaking-table use (seed 002(b)): bounds from supply pressure, a basis for the
internal-force loop, and the bounded allocator with a rate limit and a failure::

    f_min, f_max = force_bounds(28e6, 0.0, np.full(8, 0.0013))      # ±36.4 kN
    trk = NullSpaceTracker.from_jacobian(J_home, mode="reference")
    E_state = trk.initial_state()
    alloc = QPAllocator(8, f_min, f_max, rho=0.1, df_max_N=4e3)     # backend "daqp"
    ...
    E, E_state, info = trk.step(E_state, J)            # continuous 8x2 basis
    res = alloc.solve(J, F, E=E, f_prev_N=f_prev)      # AllocationResult
    f_prev = res.f_N                                   # res.status: Status.OK / FALLBACK
    alloc.set_failed(5)                                # actuator 6 lost: f_6 = 0

Inside a ``casadi.Function`` law use :func:`null_basis_function` (keeps
:math:`E_{k-1}` in the law state), :func:`analytic_allocation_function` and, for the
bounded QP, :func:`null_space_qp_function`: because only :math:`m = n - k = 2`
directions are free, the QP is solved exactly by enumerating its 137 candidate
points in closed form (no iterations, fixed cost, compiles to C through
``optctl.codegen``), with a direction-preserving fallback (:math:`J^T f = \alpha F`,
largest reachable :math:`\alpha`) when the demand is infeasible.

Package layout
--------------
========================================  ==============================================
:mod:`optctl.allocation.allocator`        :class:`QPAllocator`, :class:`AllocationResult`,
                                          :func:`force_bounds`, :data:`DEFAULT_BACKEND`
:mod:`optctl.allocation.backends`         the QP backend layer shared with the MPC
                                          solvers: :func:`solve_qp` -> :class:`QPResult`,
                                          :class:`OSQPWorkspace`, :func:`available_backends`
:mod:`optctl.allocation.nullspace`        continuous null-space bases: :class:`NullSpaceTracker`,
                                          :func:`track_null_basis`, :func:`null_basis_function`, ...
:mod:`optctl.allocation.closed_form`      :func:`pinv_allocation`, :func:`box_qp`,
                                          :func:`null_space_qp` (+ their ``casadi.Function`` forms)
========================================  ==============================================

Every public name of these modules is importable from :mod:`optctl.allocation`.
"""


from optctl.allocation.allocator import DEFAULT_BACKEND, AllocationResult, QPAllocator, force_bounds
from optctl.allocation.backends import (
    QP_STATUSES,
    OSQPWorkspace,
    QPResult,
    _QPData,  # noqa: F401 - the raw backend call of ``optctl bench alloc``
    available_backends,
    available_solvers,
    solve_qp,
)
from optctl.allocation.closed_form import (
    analytic_allocation_function,
    box_qp,
    internal_force,
    null_space_qp,
    null_space_qp_function,
    pinv_allocation,
)
from optctl.allocation.nullspace import (
    NullSpaceTracker,
    null_basis_function,
    null_space_projector,
    reference_null_basis,
    track_null_basis,
)

__all__ = [
    "force_bounds",
    "null_space_projector",
    "reference_null_basis",
    "track_null_basis",
    "NullSpaceTracker",
    "null_basis_function",
    "pinv_allocation",
    "analytic_allocation_function",
    "internal_force",
    "box_qp",
    "null_space_qp",
    "null_space_qp_function",
    "AllocationResult",
    "QPAllocator",
    "available_backends",
    "DEFAULT_BACKEND",
    "QPResult",
    "QP_STATUSES",
    "solve_qp",
    "OSQPWorkspace",
    "available_solvers",
]
