"""Batched systems: B closed loops of one scenario, differing in their initial pose, as one set of
LeafSystems (float only).

Each system is the batched twin of a single-run system (``camera``, ``feature_extraction``,
``controller``, ``free_camera``, ``supervisor``; for the kinematic SCARA ``robot_controller``,
the ideal servo and ``scara.HeadKinematics``), built on the same geometry functions in their
batch forms (``geometry.*_batch``), which share their equations with the single forms, and, for
the SCARA, on the same plant calls, sample by sample. Ports carry
the B samples' vectors component by component (component-major, the layout the batch forms compute
in, so nothing is transposed between systems): ``X_WC`` is ``(qw of every sample, qx of every
sample, ..., pz of every sample)`` (7B), a (7, B) array read row by row; likewise ``features``
(nf, B), ``camera_twist`` (6, B), ``point_depths`` (n, B); statuses are B codes. ``to_batch``
and ``from_batch`` convert to and from the (B, width) view.

A sample stops where its single run would: at the first control sample whose status is not
``RUNNING``. Every status is a function of the sample's state (its pose, or the SCARA's joints),
so once the plant freezes a sample (it stops moving, keeps its state) its status stays; the
``BatchSupervisor`` records the status and the step at which it stopped.
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem, ValueProducer

from drake_ibvs import geometry
from drake_ibvs.conventions import ArmLaw, JacobianKind, Status
from drake_ibvs.geometry.scalars import batch_rows
from drake_ibvs.systems import scara
from drake_ibvs.systems.camera import image_point_order
from drake_ibvs.systems.controller import IbvsParameters
from drake_ibvs.systems.free_camera import check_latency
from drake_ibvs.systems.robot_controller import SCARA_TWIST_SELECTION, RobotController_


def to_batch(vector, width: int) -> np.ndarray:
    """The (B, width) view of a component-major port vector (width x B values)."""
    return np.asarray(vector).reshape(width, -1).T


def from_batch(a) -> np.ndarray:
    """The component-major port vector of a batch (B, ...) (a view when ``a`` is laid out so)."""
    return batch_rows(a).reshape(-1)


class BatchCamera(LeafSystem):
    """``GeometricCamera`` for B poses at once.

    .. pydrake_system::

        name: BatchCamera
        input_ports:
        - X_WC
        output_ports:
        - image_points
        - image_status
        - point_depths

    - ``X_WC``: B poses ``[qw, qx, qy, qz, px, py, pz]`` (7 x B).
    - ``image_points``: each sample's image points, in ``GeometricCamera``'s layout (4n or 2n x B).
    - ``image_status``: each sample's ``Status`` code (B): ``POINT_BEHIND_CAMERA``,
      ``FEATURE_OUT_OF_VIEW`` (with a sensor) or ``RUNNING``, by ``GeometricCamera.status_of``'s
      rule.
    - ``point_depths``: each sample's point depths Z in C (n x B).

    Args:
        p_WP: target points in W, n x 3 (m).
        focal_length: f (m).
        baseline: d (m) for a stereo head; None for one camera centred at C.
        sensor: an ``ImageSensor``, or None for an unbounded image plane.
        min_depth: see ``GeometricCamera``.
        batch_size: B.
    """

    def __init__(self, p_WP, focal_length, baseline, sensor, min_depth, batch_size):
        super().__init__()
        self.p_WP = np.array(p_WP, dtype=float).reshape(-1, 3)
        self.focal_length = float(focal_length)
        self.baseline = None if baseline is None else float(baseline)
        self.sensor = sensor
        self.min_depth = float(min_depth)
        self.batch_size = B = int(batch_size)
        n = self.num_points = self.p_WP.shape[0]
        self.is_stereo = self.baseline is not None
        self.num_features = (4 if self.is_stereo else 2) * n
        self._image_order = image_point_order(n, self.is_stereo)
        self._X_WC = self.DeclareVectorInputPort("X_WC", 7 * B)
        # Points, features and statuses of every sample, computed once per pose.
        self._view = self.DeclareCacheEntry(
            "view",
            ValueProducer(allocate=AbstractValue.Make(()).Clone, calc=self._calc_view),
            prerequisites_of_calc={self.input_port_ticket(self._X_WC.get_index())},
        )
        after_view = {self._view.ticket()}
        self.DeclareVectorOutputPort(
            "image_points",
            self.num_features * B,
            lambda context, out: out.SetFromVector(self.view(context)[1].reshape(-1)),
            prerequisites_of_calc=after_view,
        )
        self.DeclareVectorOutputPort(
            "image_status",
            B,
            lambda context, out: out.SetFromVector(self.view(context)[2]),
            prerequisites_of_calc=after_view,
        )
        self.DeclareVectorOutputPort(
            "point_depths",
            n * B,
            lambda context, out: out.SetFromVector(from_batch(self.view(context)[0][:, :, 2])),
            prerequisites_of_calc=after_view,
        )

    def view(self, context):
        """``(p_CP (B, n, 3), image points (nf, B), status codes (B))`` at the input poses."""
        return self._view.Eval(context)

    def _calc_view(self, context, value):
        p_CP = geometry.points_in_camera_batch(to_batch(self._X_WC.Eval(context), 7), self.p_WP)
        image_points = batch_rows(self.project(p_CP))[self._image_order]
        value.set_value((p_CP, image_points, self.status_of(p_CP)))

    def project(self, p_CP):
        """The features (B, nf) of points ``p_CoP_C`` (B, n, 3)."""
        if self.is_stereo:
            return geometry.stereo_project_batch(p_CP, self.focal_length, self.baseline)
        return geometry.mono_project_batch(p_CP, self.focal_length)

    def status_of(self, p_CP) -> np.ndarray:
        """Status codes (B, float) of points at ``p_CoP_C`` (B, n, 3): ``GeometricCamera``'s rule."""
        status = np.zeros(len(p_CP))
        behind = p_CP[:, :, 2].min(axis=1) < self.min_depth
        status[behind] = float(Status.POINT_BEHIND_CAMERA)
        if self.sensor is not None:
            # As GeometricCamera.in_view: every point of every image on the sensor.
            in_front = ~behind
            s = self.project(p_CP[in_front])
            x, y = geometry.image_points(s, self.is_stereo)
            in_view = np.all(self.sensor.contains(x, y), axis=(-2, -1))
            status[np.flatnonzero(in_front)[~in_view]] = float(Status.FEATURE_OUT_OF_VIEW)
        return status


class BatchFeatureExtractor(LeafSystem):
    """``GeometricFeatureExtractor`` for B samples: each sample's image points reordered into its
    features (paper eq. 2 order).

    .. pydrake_system::

        name: BatchFeatureExtractor
        input_ports:
        - image_points
        - image_status
        output_ports:
        - features
        - feature_status

    Args:
        num_points: n.
        stereo: two images or one.
        batch_size: B.
    """

    def __init__(self, num_points, stereo, batch_size):
        super().__init__()
        self.num_points = int(num_points)
        self.stereo = bool(stereo)
        self.batch_size = B = int(batch_size)
        size = (4 if self.stereo else 2) * self.num_points
        self._from_image_points = np.argsort(image_point_order(self.num_points, self.stereo))
        self._image_points = self.DeclareVectorInputPort("image_points", size * B)
        self._image_status = self.DeclareVectorInputPort("image_status", B)
        self.DeclareVectorOutputPort(
            "features",
            size * B,
            lambda context, out: out.SetFromVector(
                self._image_points.Eval(context).reshape(size, B)[self._from_image_points].ravel()
            ),
            prerequisites_of_calc={self.input_port_ticket(self._image_points.get_index())},
        )
        self.DeclareVectorOutputPort(
            "feature_status",
            B,
            lambda context, out: out.SetFromVector(self._image_status.Eval(context)),
            prerequisites_of_calc={self.input_port_ticket(self._image_status.get_index())},
        )


class BatchIbvsController(LeafSystem):
    """``IbvsController`` for B samples: ``V = -lambda J^+ (s - s_d)`` for each.

    .. pydrake_system::

        name: BatchIbvsController
        input_ports:
        - features
        - desired_features
        - feature_status
        - point_depths (mono_current and mono_mean only)
        output_ports:
        - camera_twist
        - status

    The same law, checks and order as ``IbvsController.compute_twist`` (feature status, divergence,
    disparity, rank), per sample; the desired features (nf) are shared. ``camera_twist`` (6B) and
    ``status`` (B) as the single controller's (direct feedthrough; the robot applies the
    command late, ``BatchFreeCamera``, ``BatchJointIntegrator``). Numeric parameters ``gain`` (index 0) and ``calibration`` (index 1,
    ``[f, d]``), shared by the samples.

    Args:
        parameters: an ``IbvsParameters`` (its ``max_error_norm`` is unused: see below).
        max_error_norms: each sample's divergence threshold on ``||s - s_d||`` (B, m).
    """

    def __init__(self, parameters: IbvsParameters, max_error_norms):
        super().__init__()
        self.parameters = parameters
        self.kind = parameters.kind
        self.num_points = parameters.num_points
        self.num_features = nf = parameters.num_features
        self.twist_selection = (
            None if parameters.twist_selection is None else list(parameters.twist_selection)
        )
        self.rank_tolerance = parameters.rank_tolerance
        self._max_error_norm_squared = np.asarray(max_error_norms, dtype=float) ** 2
        self.batch_size = B = len(self._max_error_norm_squared)
        self._desired_depths = (
            None
            if parameters.desired_depths is None
            else np.array(parameters.desired_depths, dtype=float)
        )
        self._desired_cache = None
        self._features = self.DeclareVectorInputPort("features", nf * B)
        self._desired_features = self.DeclareVectorInputPort("desired_features", nf)
        self._feature_status = self.DeclareVectorInputPort("feature_status", B)
        self._point_depths = (
            self.DeclareVectorInputPort("point_depths", self.num_points * B)
            if self.kind.needs_depths
            else None
        )
        self._gain_index = self.DeclareNumericParameter(BasicVector([parameters.gain]))
        baseline = 0.0 if parameters.baseline is None else parameters.baseline
        self._calibration_index = self.DeclareNumericParameter(
            BasicVector([parameters.focal_length, baseline])
        )
        self._command = self.DeclareCacheEntry(
            "command",
            ValueProducer(allocate=AbstractValue.Make(()).Clone, calc=self._calc_command),
            prerequisites_of_calc={self.all_input_ports_ticket(), self.all_parameters_ticket()},
        )
        after_command = {self._command.ticket()}
        self.DeclareVectorOutputPort(
            "status",
            B,
            lambda context, out: out.SetFromVector(self.evaluate_command(context)[1]),
            prerequisites_of_calc=after_command,
        )
        self.DeclareVectorOutputPort(
            "camera_twist",
            6 * B,
            lambda context, out: out.SetFromVector(from_batch(self.evaluate_command(context)[0])),
            prerequisites_of_calc=after_command,
        )

    def set_gain(self, context, gain: float) -> None:
        context.get_mutable_numeric_parameter(self._gain_index).SetAtIndex(0, gain)

    def set_calibration(self, context, focal_length: float, baseline: float | None = None):
        calibration = context.get_mutable_numeric_parameter(self._calibration_index)
        calibration.SetAtIndex(0, focal_length)
        if baseline is not None:
            calibration.SetAtIndex(1, baseline)

    def evaluate_command(self, context):
        """``(V (B, 6), status codes (B))`` at the current inputs (cached)."""
        return self._command.Eval(context)

    def _calc_command(self, context, value):
        calibration = context.get_numeric_parameter(self._calibration_index)
        value.set_value(
            self.compute_twist(
                to_batch(self._features.Eval(context), self.num_features),
                self._desired_features.Eval(context),
                self._feature_status.Eval(context),
                None
                if self._point_depths is None
                else to_batch(self._point_depths.Eval(context), self.num_points),
                context.get_numeric_parameter(self._gain_index).GetAtIndex(0),
                calibration.GetAtIndex(0),
                calibration.GetAtIndex(1),
            )
        )

    def jacobian(self, s, s_desired, point_depths, focal_length, baseline) -> np.ndarray:
        """The image Jacobians (B, nf, 6) at features s (B, nf): ``IbvsController.jacobian``."""
        f = focal_length
        if self.kind is JacobianKind.STEREO:
            return geometry.stereo_image_jacobian_batch(s, f, baseline)
        J_desired = self._desired_interaction_matrix(s_desired, f)
        if self.kind is JacobianKind.MONO_DESIRED:
            return np.broadcast_to(J_desired, (len(s), *J_desired.shape))
        J_current = geometry.mono_interaction_matrix_batch(s, point_depths, f)
        if self.kind is JacobianKind.MONO_CURRENT:
            return J_current
        return 0.5 * (J_current + J_desired)

    def _desired_interaction_matrix(self, s_desired, f):
        key = (s_desired.tobytes(), f)
        if self._desired_cache is None or self._desired_cache[0] != key:
            J = geometry.mono_interaction_matrix(s_desired, self._desired_depths, f)
            self._desired_cache = (key, J)
        return self._desired_cache[1]

    def compute_twist(self, s, s_desired, feature_status, point_depths, gain, f, d):
        """``(V (B, 6), status codes (B))``: ``IbvsController.compute_twist`` of each sample."""
        status = np.array(feature_status, dtype=float)
        V = np.zeros((6, len(s))).T  # component-major, as the ports
        e = s - s_desired
        pending = status == 0.0
        diverged = pending & (np.einsum("bi,bi->b", e, e) > self._max_error_norm_squared)
        status[diverged] = float(Status.DIVERGED)
        pending &= ~diverged
        if self.kind.is_stereo:
            invalid = pending & (geometry.disparities(s).min(axis=-1) <= 0.0)
            status[invalid] = float(Status.INVALID_DISPARITY)
            pending &= ~invalid
        index = np.flatnonzero(pending)
        if len(index) < len(s):
            s, e = s[index], e[index]
            point_depths = None if point_depths is None else point_depths[index]
        J = self.jacobian(s, s_desired, point_depths, f, d)
        if self.twist_selection is not None:
            J = J[:, :, self.twist_selection]
        E, ok = geometry.pseudo_inverse_apply_batch(J, e, self.rank_tolerance)
        status[index[~ok]] = float(Status.SINGULAR_JACOBIAN)
        adaptive = self.parameters.adaptive_gain
        if adaptive is not None:  # one lambda per sample, as the single law's
            gain = adaptive(np.max(np.abs(e[ok]), axis=1) / f)[:, None]
        if self.twist_selection is None:
            V[index[ok]] = -gain * E[ok]
        else:
            V[np.ix_(index[ok], self.twist_selection)] = -gain * E[ok]
        return V, status


class BatchFreeCamera(LeafSystem):
    """``FreeCamera`` for B samples; a sample whose status is not ``RUNNING`` does not move.

    .. pydrake_system::

        name: BatchFreeCamera
        input_ports:
        - camera_twist
        - status
        output_ports:
        - X_WC

    Discrete state: group 0, the B poses (7 x B), updated every ``period`` by
    ``X_WC <- X_WC exp(tau [V_{k-1}]) exp((T - tau) [V_k])`` (``FreeCamera``'s update, with
    ``geometry.integrate_body_twist_batch``) for the samples whose ``status`` is 0; the others keep
    their pose (where a single run stops). With a latency tau > 0, group 1 holds the twists
    ``V_{k-1}`` (6 x B).

    Args:
        period: T (s).
        x_WC_initial: the initial poses, (B, 7).
        latency: tau (s), 0 <= tau <= T.
    """

    def __init__(self, period, x_WC_initial, latency=0.0):
        super().__init__()
        self.period, self.latency = check_latency(period, latency)
        self.x_WC_initial = np.array(x_WC_initial, dtype=float).reshape(-1, 7)
        self.batch_size = B = len(self.x_WC_initial)
        self._camera_twist = self.DeclareVectorInputPort("camera_twist", 6 * B)
        self._status = self.DeclareVectorInputPort("status", B)
        state = self.DeclareDiscreteState(from_batch(self.x_WC_initial))
        if self.latency > 0.0:
            self.DeclareDiscreteState(6 * B)  # V_{k-1}
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=self.period, offset_sec=0.0, update=self._update
        )
        self.DeclareStateOutputPort("X_WC", state)

    def _update(self, context, discrete_state):
        x = to_batch(context.get_discrete_state(0).CopyToVector(), 7)
        twist = self._camera_twist.Eval(context)
        V = to_batch(twist, 6)
        moving = np.flatnonzero(self._status.Eval(context) == 0.0)
        pieces = [(V, self.period - self.latency)]  # tau = T: V_k waits for the next period
        if self.latency > 0.0:
            pieces.insert(
                0, (to_batch(context.get_discrete_state(1).CopyToVector(), 6), self.latency)
            )
            discrete_state.get_mutable_vector(1).SetFromVector(twist)
            if self.latency == self.period:
                pieces.pop()
        for twists, dt in pieces:
            if len(moving) == len(x):
                x = geometry.integrate_body_twist_batch(x, twists, dt)
            elif len(moving):
                x[moving] = geometry.integrate_body_twist_batch(x[moving], twists[moving], dt)
        discrete_state.get_mutable_vector(0).SetFromVector(from_batch(x))


class BatchSupervisor(LeafSystem):
    """Combines the statuses, records where each sample stops (and, for a SCARA, its joint-limit
    hits), watches each sample's error for convergence, and ends the simulation when every sample
    has stopped.

    .. pydrake_system::

        name: BatchSupervisor
        input_ports:
        - status_0
        - ...
        - status_(n-1)
        - limit_flags (optional)
        - features (optional)
        output_ports:
        - status

    - ``status``: each sample's first non-zero code among the inputs (``LoopSupervisor``'s rule),
      then, with ``stop_converged``, ``CONVERGED`` where the error is at most the sample's
      threshold, or 0: what the plant freezes a sample on.
    - ``limit_flags``: the ``BatchRobotController``'s (2 x B); its second row (joints stopped at a
      position limit) counts as a joint-limit hit at every sample up to and including the one at
      which the sample stops, as ``simulate`` counts them.
    - ``features``: the features (nf x B) whose distance to ``desired_features`` is each sample's
      error norm e_k.

    Discrete state ``[codes, steps, limit hits, converged steps]`` (B each): at each control
    sample t_k = k T (a periodic update) a sample whose status turns non-zero for the first time
    gets that code and k (steps -1 while it runs), and a running sample whose error is at most its
    threshold for the first time (with no failure at that sample) gets k as its converged step.
    A periodic publish at the same samples keeps the error norms of the last ``window`` + 1
    samples of every sample still running (a ring buffer: what ``simulation.classify`` fits the
    contraction rate on) and returns ``ReachedTermination`` when every status is non-zero, so
    ``AdvanceTo`` stops there, as ``LoopSupervisor`` stops a single run. The update at the last
    sample of a run does not happen (a run ends before it): read the result with ``stops``, which
    includes the current sample.

    Args:
        period: the control period T (s).
        batch_size: B.
        num_inputs: how many status inputs.
        count_limit_hits: add the ``limit_flags`` input.
        desired_features: s* (nf,): add the ``features`` input and watch the errors.
        thresholds: each sample's convergence threshold (B; ``simulation.convergence_threshold``).
        window: the rate window W (``simulation.rate_window``).
        stop_converged: freeze a sample at the first sample it converged at.
    """

    def __init__(
        self,
        period,
        batch_size,
        num_inputs=1,
        count_limit_hits=False,
        desired_features=None,
        thresholds=None,
        window=1,
        stop_converged=False,
    ):
        super().__init__()
        self.period = float(period)
        self.batch_size = B = int(batch_size)
        self._inputs = [self.DeclareVectorInputPort(f"status_{i}", B) for i in range(num_inputs)]
        self._limit_flags = (
            self.DeclareVectorInputPort("limit_flags", 2 * B) if count_limit_hits else None
        )
        self.desired_features = None
        self._features = None
        if desired_features is not None:
            self.desired_features = np.asarray(desired_features, dtype=float).reshape(-1, 1)
            self.thresholds = np.asarray(thresholds, dtype=float).reshape(B)
            self._features = self.DeclareVectorInputPort("features", len(self.desired_features) * B)
        self.window = int(window)
        self.stop_converged = bool(stop_converged) and self._features is not None
        self._tail = np.zeros((B, self.window + 1))
        self._failure = self.DeclareVectorOutputPort(
            "failure_status",
            B,
            lambda context, out: out.SetFromVector(self.failure_status(context)),
            prerequisites_of_calc={self.all_input_ports_ticket()},
        )
        self._status = self.DeclareVectorOutputPort(
            "status",
            B,
            lambda context, out: out.SetFromVector(self.status(context)),
            prerequisites_of_calc={self.all_input_ports_ticket()},
        )
        self.DeclareDiscreteState(
            np.concatenate([np.zeros(B), -np.ones(B), np.zeros(B), -np.ones(B)])
        )
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=self.period, offset_sec=0.0, update=self._update
        )
        self.DeclarePeriodicPublishEvent(
            period_sec=self.period, offset_sec=0.0, publish=self._check
        )

    def failure_status(self, context) -> np.ndarray:
        """Each sample's first non-zero status code among the inputs, or 0 (B)."""
        status = np.array(self._inputs[0].Eval(context))
        for port in self._inputs[1:]:
            status = np.where(status != 0.0, status, port.Eval(context))
        return status

    def error_norms(self, context) -> np.ndarray:
        """Each sample's error norm ||s - s*|| (B)."""
        nf = len(self.desired_features)
        features = np.asarray(self._features.Eval(context)).reshape(nf, -1)
        return np.linalg.norm(features - self.desired_features, axis=0)

    def status(self, context) -> np.ndarray:
        """The status the plant freezes samples on (B): the failures, then (``stop_converged``)
        ``CONVERGED`` where the error is at most the threshold."""
        status = np.array(self._failure.Eval(context))
        if self.stop_converged:
            converged = (status == 0.0) & (self.error_norms(context) <= self.thresholds)
            status[converged] = float(Status.CONVERGED)
        return status

    def _record(self, context, state):
        B = self.batch_size
        codes, steps, hits = state[:B], state[B : 2 * B], state[2 * B : 3 * B]
        converged_steps = state[3 * B :]
        running = codes == 0.0
        k = int(round(context.get_time() / self.period))
        if self._limit_flags is not None:
            hits += running & (self._limit_flags.Eval(context)[B:] != 0.0)
        if self._features is not None:
            reached = (
                running
                & (converged_steps < 0.0)
                & (self._failure.Eval(context) == 0.0)
                & (self.error_norms(context) <= self.thresholds)
            )
            converged_steps[reached] = k
        status = self._status.Eval(context)
        first = running & (status != 0.0)
        codes[first] = status[first]
        steps[first] = k
        return codes, steps, hits, converged_steps

    def _update(self, context, discrete_state):
        state = context.get_discrete_state_vector().CopyToVector()
        self._record(context, state)
        discrete_state.get_mutable_vector(0).SetFromVector(state)

    def _check(self, context):
        if self._features is not None:
            k = int(round(context.get_time() / self.period))
            B = self.batch_size
            state = context.get_discrete_state_vector().get_value()
            # Samples still running before this sample's record (this sample included: it may be
            # the one a sample stops or converges at).
            active = (state[:B] == 0.0) & (state[3 * B :] < 0.0)
            if k == 0:
                self._tail[:] = 0.0
            self._tail[active, k % (self.window + 1)] = self.error_norms(context)[active]
        if np.all(self._status.Eval(context) != 0.0):
            return EventStatus.ReachedTermination(self, "every sample stopped")
        return EventStatus.Succeeded()

    def stops(self, context):
        """``(codes, steps, limit hits, converged steps)`` (B each) up to and including the current
        sample: each sample's first non-zero status and the step it appeared at (0 and -1 for a
        sample still running), its joint-limit hits, and the first sample at which its error was
        at most its threshold (-1: never)."""
        codes, steps, hits, converged_steps = self._record(
            context, context.get_discrete_state_vector().CopyToVector()
        )
        return codes, steps.astype(int), hits.astype(int), converged_steps.astype(int)

    def error_tails(self, end_steps) -> list:
        """Each sample's error norms of the samples max(0, end - W) .. end (``end_steps``: B
        sample indices, each at most the last sample recorded for it)."""
        size = self.window + 1
        tails = []
        for b, end in enumerate(np.asarray(end_steps, dtype=int)):
            ks = np.arange(max(0, end - self.window), end + 1)
            tails.append(self._tail[b, ks % size])
        return tails


# ---- the kinematic SCARA ---------------------------------------------------------------------------


class BatchHeadKinematics(LeafSystem):
    """``HeadKinematics`` for B samples: the plant's own forward kinematics, sample by sample.

    .. pydrake_system::

        name: BatchHeadKinematics
        input_ports:
        - joint_positions
        output_ports:
        - X_WC

    ``joint_positions`` (4 x B) to the true head frames ``X_WC`` (7 x B). Not vectorised: each
    sample is one call of the MultibodyPlant's kinematics (the same calls as the single system).

    Args:
        batch_size: B.
        mounting_error: see ``HeadKinematics``.
    """

    def __init__(self, batch_size, mounting_error=None):
        super().__init__()
        self.batch_size = B = int(batch_size)
        self.mounting_error = RigidTransform() if mounting_error is None else mounting_error
        self._mount = None if self.mounting_error.IsExactlyIdentity() else self.mounting_error
        self._plant = scara.plant_of_scalar(float)
        self._plant_context = self._plant.CreateDefaultContext()
        self._head = self._plant.GetFrameByName(scara.HEAD_FRAME)
        self._world = self._plant.world_frame()
        self._q = self.DeclareVectorInputPort("joint_positions", scara.NUM_JOINTS * B)
        self.DeclareVectorOutputPort(
            "X_WC",
            7 * B,
            lambda context, out: out.SetFromVector(
                from_batch(self.head_poses(to_batch(self._q.Eval(context), scara.NUM_JOINTS)))
            ),
            prerequisites_of_calc={self.input_port_ticket(self._q.get_index())},
        )

    def head_poses(self, q) -> np.ndarray:
        """X_WC (B, 7) at joint positions q (B, 4)."""
        out = np.empty((len(q), 7))
        for b, q_b in enumerate(q):
            self._plant.SetPositions(self._plant_context, q_b)
            X = self._plant.CalcRelativeTransform(self._plant_context, self._world, self._head)
            if self._mount is not None:
                X = X @ self._mount
            out[b, :4] = X.rotation().ToQuaternion().wxyz()
            out[b, 4:] = X.translation()
        return out


class BatchRobotController(LeafSystem):
    """``RobotController`` (direct feedthrough) for B samples.

    .. pydrake_system::

        name: BatchRobotController
        input_ports:
        - camera_twist
        - joint_positions
        output_ports:
        - joint_velocity_command
        - limit_flags
        - status

    The head Jacobian of each sample from a single ``RobotController``'s ``head_jacobian`` (the
    plant's, sample by sample), the law's solve by ``geometry.pseudo_inverse_apply_batch`` (the
    same rank test), then ``RobotController.apply_limits``'s rules vectorised: ``camera_twist``
    (6 x B), ``joint_positions`` (4 x B) to ``joint_velocity_command`` (4 x B), ``limit_flags``
    (2 x B: ``[velocity_scaled, joints_stopped]``) and ``status`` (B: ``ARM_SINGULARITY`` or 0).

    Args:
        law: an ``ArmLaw``.
        period: the control period T (s).
        batch_size: B.
    """

    def __init__(self, law, period, batch_size):
        super().__init__()
        self.single = RobotController_[float](law, period)
        self.law = self.single.law
        self.period = self.single.period
        self.limits = self.single.limits
        self.batch_size = B = int(batch_size)
        n = scara.NUM_JOINTS
        self._twist = self.DeclareVectorInputPort("camera_twist", 6 * B)
        self._q = self.DeclareVectorInputPort("joint_positions", n * B)
        self._command = self.DeclareCacheEntry(
            "command",
            ValueProducer(allocate=AbstractValue.Make(()).Clone, calc=self._calc_command),
            prerequisites_of_calc={self.all_input_ports_ticket()},
        )
        after = {self._command.ticket()}
        for name, index in (("joint_velocity_command", 0), ("limit_flags", 1), ("status", 2)):
            self.DeclareVectorOutputPort(
                name,
                (n, 2, 1)[index] * B,
                lambda context, out, i=index: out.SetFromVector(
                    np.ravel(self._command.Eval(context)[i])
                ),
                prerequisites_of_calc=after,
            )

    def _calc_command(self, context, value):
        qdot, flags, status = self.joint_velocities(
            to_batch(self._twist.Eval(context), 6),
            to_batch(self._q.Eval(context), scara.NUM_JOINTS),
        )
        value.set_value((batch_rows(qdot), batch_rows(flags), status))

    def joint_velocities(self, V, q):
        """``(qdot (B, 4), flags (B, 2), status codes (B))``: ``RobotController.joint_velocities``
        of each sample."""
        J = np.array([self.single.head_jacobian(q_b) for q_b in q])
        if self.law is ArmLaw.CONSISTENT:
            rows = list(SCARA_TWIST_SELECTION)
            J, V = J[:, rows], V[:, rows]
        qdot, ok = geometry.pseudo_inverse_apply_batch(J, V, self.single.rank_tolerance)
        qdot = np.array(qdot)
        flags = np.zeros((len(q), 2))
        status = np.where(ok, 0.0, float(Status.ARM_SINGULARITY))
        if np.any(ok):
            qdot[ok], flags[ok] = self.apply_limits(qdot[ok], q[ok])
        return qdot, flags, status

    def apply_limits(self, qdot, q):
        """``(qdot, flags)``: ``RobotController.apply_limits`` of each sample (B, 4)."""
        ratio = np.max(np.abs(qdot) / self.limits.velocity, axis=1)
        scaled = ratio > 1.0
        qdot = np.divide(qdot, ratio[:, None], out=np.array(qdot), where=scaled[:, None])
        q_next = q + self.period * qdot
        above = q_next > self.limits.upper
        below = q_next < self.limits.lower
        stopped = np.count_nonzero(above | below, axis=1)
        qdot = np.where(above, (self.limits.upper - q) / self.period, qdot)
        qdot = np.where(below, (self.limits.lower - q) / self.period, qdot)
        return qdot, np.column_stack([scaled.astype(float), stopped.astype(float)])


class BatchJointIntegrator(LeafSystem):
    """The ideal velocity servo for B samples, ``q[k+1] = q[k] + T qdot_cmd[k]``
    (``DiscreteTimeIntegrator``'s update), or with a latency tau > 0
    ``q[k+1] = q[k] + tau qdot_cmd[k-1] + (T - tau) qdot_cmd[k]`` (``scara.LatentJointIntegrator``,
    the held commands in discrete state group 1); a sample whose ``status`` is not 0 does not move.

    .. pydrake_system::

        name: BatchJointIntegrator
        input_ports:
        - joint_velocity_command
        - status
        output_ports:
        - joint_positions

    Args:
        period: T (s).
        q_initial: (B, 4).
        latency: tau (s), 0 <= tau <= T.
    """

    def __init__(self, period, q_initial, latency=0.0):
        super().__init__()
        self.period, self.latency = check_latency(period, latency)
        self.q_initial = np.array(q_initial, dtype=float).reshape(-1, scara.NUM_JOINTS)
        B = len(self.q_initial)
        self._command = self.DeclareVectorInputPort("joint_velocity_command", scara.NUM_JOINTS * B)
        self._status = self.DeclareVectorInputPort("status", B)
        state = self.DeclareDiscreteState(from_batch(self.q_initial))
        if self.latency > 0.0:
            self.DeclareDiscreteState(scara.NUM_JOINTS * B)  # qdot_cmd[k-1]
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=self.period, offset_sec=0.0, update=self._update
        )
        self.DeclareStateOutputPort("joint_positions", state)

    def _update(self, context, discrete_state):
        n = scara.NUM_JOINTS
        q = to_batch(context.get_discrete_state(0).CopyToVector(), n)
        command = self._command.Eval(context)
        qdot = to_batch(command, n)
        moving = self._status.Eval(context) == 0.0
        tau = self.latency
        if tau == 0.0:
            q[moving] = q[moving] + self.period * qdot[moving]
        else:
            previous = to_batch(context.get_discrete_state(1).CopyToVector(), n)
            # The single integrator's order of operations, so the two agree to round-off.
            moved = q[moving] + tau * previous[moving]
            if tau < self.period:
                moved = moved + (self.period - tau) * qdot[moving]
            q[moving] = moved
            discrete_state.get_mutable_vector(1).SetFromVector(command)
        discrete_state.get_mutable_vector(0).SetFromVector(from_batch(q))
