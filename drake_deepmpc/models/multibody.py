"""The controller's model from a continuous `MultibodyPlant`.

State x = [q; v], input u = the actuation in the model's units (see
``actuation_scale``). The discretization is semi-implicit (symplectic) Euler
on the plant's own dynamics v̇ = M(q)⁻¹(τ(q, v) + B τ_u):

    v_{t+1} = v_t + Ts·v̇(q_t, v_t, τ_u),   q_{t+1} = q_t + Ts·v_{t+1},

which keeps eq. (1)'s form since v̇ is affine in τ_u:

    f(x) = [q + Ts v + Ts² a₀; v + Ts a₀],  a₀ = v̇(q, v, 0),
    g(x) = [Ts² M⁻¹B S; Ts M⁻¹B S],          S = diag(actuation_scale).

Semi-implicit rather than explicit Euler: it does not add energy to an
undamped pendulum, so the model's and the plant's swings agree over a
horizon. It needs q̇ = v (no quaternion floating base).
"""

from __future__ import annotations

import xml.etree.ElementTree as ElementTree

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import MultibodyForces_
from pydrake.symbolic import Expression, Jacobian, MakeVectorVariable

from drake_deepmpc.models.control_affine import input_box
from drake_deepmpc.models.drake_system import SystemModel, built_system, recipe
from drake_deepmpc.models.symbolic import NotTraceableError, compile_rows

#: Drake's file_type of model text by the text's root element.
_TEXT_FILE_TYPES = {"robot": "urdf", "sdf": "sdf"}


def is_model_text(source):
    """Whether ``source`` is the text of a model rather than a path or URL:
    an XML document begins with '<', which no path or URL does.

    Args:
        source: What the caller gave as the model: text, a path or a URL.
    """
    return isinstance(source, str) and source.lstrip().startswith("<")


def model_text_file_type(text, file_type=None):
    """Drake's file_type of model ``text``: ``file_type`` if given, else by
    the text's root element.

    Args:
        text: A URDF's or SDF's text.
        file_type: Drake's file type ("urdf", "sdf", ...), or None to read it
            from the root element.

    Raises:
        ValueError: naming ``file_type`` when it is not one Drake parses, or
            when ``text`` is not XML or its root is neither <robot> nor <sdf>.
    """
    allowed = sorted(_TEXT_FILE_TYPES.values())
    if file_type is not None:
        if file_type not in allowed:
            raise ValueError(f"file_type={file_type!r} is invalid; allowed: {allowed}")
        return file_type
    try:
        root = ElementTree.fromstring(text.strip()).tag
    except ElementTree.ParseError as error:
        raise ValueError(
            f"model text is not XML ({error}); allowed: a URDF or SDF"
        ) from None
    if root not in _TEXT_FILE_TYPES:
        raise ValueError(
            f"model text has the root element <{root}>; allowed: <robot> (URDF) "
            f"or <sdf>, or give file_type, one of {allowed}"
        )
    return _TEXT_FILE_TYPES[root]


def parsed_plant(source):
    """A finalized continuous `MultibodyPlant` of ``source``: a URDF/SDF's
    text (:func:`is_model_text`; the format from its root element), a path
    or a ``package://`` URL.

    Args:
        source: A URDF's or SDF's text, a file path or a ``package://`` URL.

    Raises:
        ValueError: as :func:`model_text_file_type`, for text.
    """
    plant = MultibodyPlant(0.0)
    parser = Parser(plant)
    if is_model_text(source):
        instances = parser.AddModelsFromString(source, model_text_file_type(source))
    elif "://" in source:
        instances = parser.AddModels(url=source)
    else:
        instances = parser.AddModels(source)
    # Errors name a system by its name: the file's robot, not "(unnamed)".
    plant.set_name(", ".join(plant.GetModelInstanceName(i) for i in instances))
    plant.Finalize()
    return plant


class MultibodyPlantModel(SystemModel):
    """A :class:`~drake_deepmpc.models.ControlAffineModel` from a finalized
    continuous `MultibodyPlant` (see the module docstring for f and g).

    X defaults to the joint position and velocity limits, and the per-actuator
    bounds ``|τ_i| ≤ τ_max,i`` to the effort limits; both can be overridden.
    The per-actuator bounds become the paper's ||u||∞ ≤ u_max by scaling g
    (the remark under eq. 1): u_max = max_i τ_max,i and τ = S u with s_i =
    τ_max,i / u_max. The controllers convert back at their ``control`` port
    (:meth:`to_actuation`), so the plant receives newtons or newton-metres.

    Drake's effort limits are symmetric (one ``effort_limit`` per
    ``JointActuator``: ``GetEffortLowerLimits()`` is
    −``GetEffortUpperLimits()``), so a one-sided bound, e.g. a thrust
    τ ≥ 0, is given by ``input_lower`` and ``input_upper``: the box
    τ_lower ≤ τ ≤ τ_upper, inside the effort limits, with τ_max,i =
    ``max(|τ_lower,i|, |τ_upper,i|)`` in S and the model's U = [τ_lower / s_i,
    τ_upper / s_i] per component.

    A model built from a URDF/SDF (its text, a path or a URL) or from a
    factory pickles: a worker process that unpickles it parses the file
    again, once (a ``governor.replan_worker: process`` re-plan). One built
    from a live plant, or with ``plant_context``, does not.

    Args:
        plant: A finalized `MultibodyPlant` with time_step 0; or the text of
            a URDF/SDF, a path or a ``package://`` URL, parsed into one
            (:func:`parsed_plant`); or a function that builds one (a
            module-level function, or a ``functools.partial`` of one with
            arguments that pickle).
        time_step: Ts [s] of the controller.
        initial_state: x_0 = [q_0; v_0].
        state_setpoint: x^s.
        state_lower, state_upper: Override X (None: the plant's limits).
        effort_limits: Override the actuators' bounds τ_max (None: the
            plant's effort limits), one per actuator.
        input_lower, input_upper: The per-actuator box τ_lower ≤ τ ≤ τ_upper
            [N or N·m] instead of ±τ_max (None: ±τ_max); it must lie inside
            the effort limits where those are finite.
        plant_context: A context of ``plant`` whose parameters (masses,
            lengths) the model uses (None: the plant's defaults).
        jacobians: "symbolic" (compiled from the plant's inverse dynamics),
            "central_differences" or "autodiff", or None for the fastest the
            plant allows, as for :class:`SystemModel`.
        input_setpoint: u^s in the model's units (None: from x^s).

    Raises:
        ValueError: for a plant that is not finalized, is discrete, is
            registered with a SceneGraph and has collision geometry, has a
            floating base (the message says how to weld it) or q̇ ≠ v, has no
            actuators or an actuation matrix B without full column rank, for
            infinite limits
            that are not overridden (by ``effort_limits`` or the box), for a
            box outside the effort limits, or for any :class:`SystemModel`
            check.
    """

    def __init__(
        self,
        plant,
        *,
        time_step,
        initial_state,
        state_setpoint,
        state_lower=None,
        state_upper=None,
        effort_limits=None,
        plant_context=None,
        input_setpoint=None,
        jacobians=None,
        input_lower=None,
        input_upper=None,
    ):
        arguments = recipe(locals(), "plant", plant_context)
        if isinstance(plant, str):
            plant = parsed_plant(plant)
        else:
            plant = built_system(plant, "plant")
        _check_plant(plant)
        self.plant = plant
        self._B = plant.MakeActuationMatrix()
        bounded = input_lower is not None or input_upper is not None
        limits = _effort_limits(plant, effort_limits, bounded)
        box = _actuator_box(plant, limits, input_lower, input_upper)
        self.effort_limits = limits
        reach = limits if box is None else np.maximum(-box[0], box[1])
        lower, upper = _state_box(plant, state_lower, state_upper)
        super().__init__(
            plant,
            time_step=time_step,
            state_lower=lower,
            state_upper=upper,
            # The symmetric default passes u_max, so U is exactly ±u_max.
            u_max=float(np.max(limits)) if box is None else None,
            input_lower=None if box is None else box[0],
            input_upper=None if box is None else box[1],
            initial_state=initial_state,
            state_setpoint=state_setpoint,
            input_port=plant.get_actuation_input_port().get_index(),
            jacobians=jacobians,
            context=plant_context,
            actuation_scale=reach / np.max(reach),
            input_setpoint=input_setpoint,
            state_names=plant.GetStateNames(False),
            input_names=plant.GetActuatorNames(False),
        )
        self._recipe = arguments and (MultibodyPlantModel, arguments)

    def discretize(self, x, rate):
        nq = self.plant.num_positions()
        v_next = x[..., nq:] + self.time_step * rate[..., nq:]
        return np.concatenate([x[..., :nq] + self.time_step * v_next, v_next], axis=-1)

    def _trace_linearization(self):
        """(F, A, B) of rows X, U from the plant's inverse dynamics, traced
        on symbolic (q, v, v̇) and compiled: Drake's symbolic forward
        dynamics needs numbers (it factors M), its inverse dynamics does
        not. With ID(q, v, v̇) = M(q) v̇ + C(q, v) − τ_elements(q, v):

            v̇ = M⁻¹(B S u − ID(q, v, 0)),
            ∂v̇/∂x = −M⁻¹ ∂ID/∂x at v̇,   ∂v̇/∂u = M⁻¹ B S

        (the implicit function theorem on ID(q, v, v̇) = B S u), each knot's
        M solved numerically, a horizon in one batched solve.

        Raises:
            NotTraceableError: when the plant has no symbolic copy or its
                inverse dynamics does not compile.
        """
        n, nq = self.num_states, self.plant.num_positions()
        x, vdot = MakeVectorVariable(n, "x"), MakeVectorVariable(n - nq, "a")
        try:
            plant = self.plant.ToSymbolic()
            context = plant.CreateDefaultContext()
            context.SetTimeStateAndParametersFrom(self._double.context)
            context.SetContinuousState([Expression(v) for v in x])
            forces = MultibodyForces_[Expression](plant)
            plant.CalcForceElementsContribution(context, forces)
            ID = plant.CalcInverseDynamics(
                context, [Expression(v) for v in vdot], forces
            )
            M = plant.CalcMassMatrix(context)
        except (RuntimeError, TypeError, ValueError) as error:
            raise NotTraceableError(f"its dynamics do not trace ({error})") from error
        xa = np.concatenate([x, vdot])
        mass = compile_rows("mass_matrix", M, x)
        inverse_dynamics = compile_rows("inverse_dynamics", ID, xa)
        gradient = compile_rows("inverse_dynamics_gradient", Jacobian(ID, x), xa)
        Bs, Ts = self._B * self._scale, self.time_step
        identity = np.eye(n - nq)

        def linearization(X, U):
            K = len(X)
            M = mass(X)
            bias = inverse_dynamics(np.hstack([X, np.zeros((K, n - nq))]))
            a = np.linalg.solve(M, (U @ Bs.T - bias)[:, :, None])[:, :, 0]
            rhs = np.concatenate(
                [-gradient(np.hstack([X, a])), np.broadcast_to(Bs, (K, *Bs.shape))],
                axis=2,
            )
            # The semi-implicit step's chain rule: ∂v'/∂z = [0 I 0] + Ts ∂v̇/∂z,
            # ∂q'/∂z = [I 0 0] + Ts ∂v'/∂z.
            J = np.empty((K, n, rhs.shape[2]))
            J[:, nq:] = Ts * np.linalg.solve(M, rhs)
            J[:, nq:, nq:n] += identity
            J[:, :nq] = Ts * J[:, nq:]
            J[:, :nq, :nq] += identity
            F = self.discretize(X, np.hstack([X[:, nq:], a]))
            return F, J[:, :, :n], J[:, :, n:]

        return linearization

    def g(self, x):
        # Exact and cheaper than autodiff: v̇ is affine in τ with slope M⁻¹B.
        context = self._double.context
        context.SetContinuousState(np.asarray(x, dtype=float))
        M = self.plant.CalcMassMatrix(context)
        dv = self.time_step * np.linalg.solve(M, self._B * self._scale)
        return np.vstack([self.time_step * dv, dv])


def _check_plant(plant):
    if not plant.is_finalized():
        raise ValueError("plant: call MultibodyPlant.Finalize() first")
    if plant.time_step() != 0:
        raise ValueError(
            f"plant.time_step()={plant.time_step()} is invalid; allowed: 0 (a "
            "continuous plant: the model discretizes it with the controller's Ts)"
        )
    if plant.geometry_source_is_registered() and plant.num_collision_geometries():
        raise ValueError(
            "plant is registered with a SceneGraph and has collision geometry: "
            "its dynamics then need the SceneGraph's query port, which the "
            "model cannot connect; build the model from a plant of its own "
            "(MultibodyPlant(0.0) and Parser(plant) on the same file, then "
            "Finalize()) and simulate the diagram's plant"
        )
    if plant.num_actuators() == 0:
        raise ValueError("plant has no actuators; eq. (1) needs an input u")
    floating = [plant.get_body(b).name() for b in plant.GetFloatingBaseBodies()]
    if floating:
        first = floating[0]
        raise ValueError(
            f"plant has a floating base: the bodies {floating} are not welded "
            "to the world, so each gets a quaternion joint (q̇ ≠ v) and eq. (1) "
            "has no x = [q; v]; weld the base before Finalize(): "
            f"plant.WeldFrames(plant.world_frame(), plant.GetFrameByName({first!r}))"
            f', or in the URDF a joint type="fixed" from link "world" to '
            f'{first!r} (SDF: <joint type="fixed"> with <parent>world</parent>)'
        )
    nq, nv = plant.num_positions(), plant.num_velocities()
    if not plant.IsVelocityEqualToQDot():
        raise ValueError(
            f"plant has q̇ ≠ v ({nq} positions, {nv} velocities, e.g. a "
            "ball joint); the model's x = [q; v] needs q̇ = v"
        )
    B = plant.MakeActuationMatrix()
    if np.linalg.matrix_rank(B) < B.shape[1]:
        raise ValueError(
            f"plant's actuation matrix B ({B.shape[0]}x{B.shape[1]}) has rank "
            f"{np.linalg.matrix_rank(B)} < {B.shape[1]} actuators: g(x) would "
            "not be left-invertible (two actuators drive the same motion)"
        )


def _effort_limits(plant, effort_limits, bounded=False):
    """τ_max, checked: the given or the plant's limits; the plant's may be
    infinite when a box (``bounded``) bounds the actuators instead."""
    name = "effort_limits"
    if effort_limits is None:
        limits = plant.GetEffortUpperLimits()
        if bounded:
            return limits
        effort_limits, name = limits, "plant effort limits"
    limits = np.asarray(effort_limits, dtype=float)
    if limits.shape != (plant.num_actuators(),):
        raise ValueError(
            f"effort_limits={limits.tolist()} is invalid; allowed: a list of "
            f"{plant.num_actuators()} numbers in (0, inf), one per actuator"
        )
    if not np.all(np.isfinite(limits) & (limits > 0)):
        raise ValueError(
            f"{name}={limits.tolist()} is invalid; allowed: (0, inf) per "
            "actuator (give effort_limits= for a plant without effort limits)"
        )
    return limits


def _actuator_box(plant, limits, input_lower, input_upper):
    """(τ_lower, τ_upper) of the given box, checked inside the effort
    ``limits``, or None without one."""
    if input_lower is None and input_upper is None:
        return None
    lower, upper = input_box(input_lower, input_upper, plant.num_actuators())
    if np.any(lower < -limits) or np.any(upper > limits):
        raise ValueError(
            f"input_lower={lower.tolist()}, input_upper={upper.tolist()} is "
            f"invalid: outside the effort limits ±{limits.tolist()}; allowed: "
            "inside [−τ_max, τ_max] per actuator"
        )
    return lower, upper


def _state_box(plant, state_lower, state_upper):
    defaults = {
        "state_lower": (plant.GetPositionLowerLimits, plant.GetVelocityLowerLimits),
        "state_upper": (plant.GetPositionUpperLimits, plant.GetVelocityUpperLimits),
    }
    box = []
    for (name, (positions, velocities)), given in zip(
        defaults.items(), (state_lower, state_upper)
    ):
        if given is not None:
            box.append(np.asarray(given, dtype=float))
            continue
        value = np.concatenate([positions(), velocities()])
        if not np.all(np.isfinite(value)):
            raise ValueError(
                f"{name} is required: the plant's joint limits give "
                f"{value.tolist()}, which is not a finite box X"
            )
        box.append(value)
    return box
