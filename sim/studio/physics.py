"""Physics playback: the humanoid physically follows a motion, with floor contact.

Kinematic playback (:mod:`totalcap.sim.studio.playback`) moves the body exactly through the motion
but nothing touches the floor. Here the humanoid is simulated by MuJoCo
(``mj_step``, soft contacts with the floor, friction) and driven by a
contact-consistent computed-torque controller at 960 Hz (every third physics substep of
0.35 ms; its output held in between):

1. Reference ``q*, q̇*, q̈*`` from the kinematic trajectory, interpolated to the
   substep (``mj_integratePos`` between frames, so quaternions stay on the manifold).
2. Desired acceleration ``q̈_d = q̈* + Kp (q* ⊖ q) + Kd (q̇* − q̇)`` on every degree of
   freedom, root included (``⊖`` by ``mj_differentiatePos``), gains from a natural
   frequency and damping ratio.
3. **Contact consistency** (the controller does not fight the floor): at the floor
   contacts that are *held* (all but those the reference lifts: the contact point,
   carried by its body into the reference pose, higher than ``release_height`` or
   moving up faster than ``release_speed`` — heel off, toe off, a step) the contact
   point must not accelerate into the floor or along it, only have its velocity damped:
   ``q̈_c = q̈_d − W⁻¹Jᵀ (J W⁻¹ Jᵀ + δ)⁻¹ (J q̈_d − a*)``, ``a* = −Kd J q̇``, the least
   change in the metric ``W``: the mass matrix with the root's entries weighted up
   (``root_weight``), so the limbs, not the body, give way to the floor. A body held at a
   single point also keeps its desired angular acceleration (``hold_orientation``; rows
   of its angular Jacobian, ``a* = J_ω q̈_d``): the least-change correction would
   otherwise spin the light foot about its toe instead of moving the heavy body (a
   stance foot rolled 40–100° on the Bandai walk and the body fell). A reference whose stance foot slides or sinks is then
   followed everywhere but at the foot: friction keeps a planted foot planted.
4. Generalised force ``b = M q̈_c + c(q, q̇) − passive``, and contact forces planned at
   the held contacts and the sole vertices below ``support_gap`` (default 0: in the
   floor) of the bodies that have one (a friction pyramid with ``planning_friction``,
   non-negative weights by NNLS) to carry the root's 6 unactuated degrees of freedom
   (planning load on vertices still above the floor, ``support_gap`` = 5 mm, made the
   ankle torque slap the foot down onto them: foot peaks at landing twice the speed
   change the heel had, an artifact of the controller, and more contact chatter):
   ``min ‖b_root − A_root λ‖² + ε‖λ‖², λ ≥ 0``.
5. Joint torques ``τ = (b − A λ)_joints``; whatever the contacts cannot carry is a
   **residual root wrench** ``(b − A λ)_root`` (the "hand of god"), capped at
   ``residual_force_cap`` × body weight (and ``residual_torque_cap`` × weight × 1 m),
   so the residual can steady the body but never hold it up: a floating reference
   sinks onto the floor. When the cap bites, the joint torques are recomputed for
   the root's actual acceleration (so the limbs keep their relative motion). The
   applied residual is reported per frame. It measures how far the reference is from
   what a body on this floor can do: in single support the procedural walk's reference
   puts its zero-moment point a median 18 cm (90th percentile 44 cm) outside the stance
   foot's heel-toe line, and the residual follows that distance (correlation 0.8; about
   70 N there, 10 N in double support).

The contact forces that act are MuJoCo's own (elliptic cone, ``impratio`` against
creeping, torsional friction for the sole's contact patch, a stiff ``contact_timeconst``
of 2 ms, so a loaded toe sinks ~2 mm, not ~1 cm as with 5 ms; 48 substeps per 60 Hz frame
resolve it), not the planned ones, so heel strikes
decelerate the feet and the accelerometers see the impact. The accelerometer of
each frame is the mean over the substeps of the frame's window centred on the
frame time (what an Xsens strap-down integrator outputs, Δv / Δt); the other sensors
are read at the frame time. A consequence worth knowing: at 60 Hz a frame's reading
is the velocity change over 1/60 s, so a heel strike reads higher than kinematic
playback's finite difference only where the reference does not stop the foot at the
floor itself: it spreads the stop over several frames or drives the foot on into the
floor (a retargeted clip before its stance feet are planted: up to 5.5 cm deep). Where
the reference stops the heel within a frame or two, and its terminal swing decelerates the foot harder just
before (the procedural walk, most mocap landings), the two peaks are alike
(``scripts/landing_kinematics.py`` measures a reference's landings). Where physics reads more,
how much depended on the timestep while it was the controller's 1/960 s (16 substeps a frame,
where the 2 ms contact is at MuJoCo's limit of two timesteps): the mocap walks' foot ratios
were 1.45 and 2.11 there and 1.3–1.6 at 32–96 substeps, where they stay (the procedural walks'
stay at 1.0 at every timestep). Hence the finer physics step under the same controller.
:func:`accelerometer_traces_at` reads both playbacks at output rates up to the substeps' (the
strap-down output of the substeps' readings, ``PhysicsPlayback(record_substeps=True)``), where
the floor's stop, a few ms long, reads well above the reference's, which its frames spread over
1/60 s; those sub-frame readings also carry the contact solver's single-substep impulses and
depend on the timestep and the contact's stiffness, so they are for diagnosis, not a sensor
model. Landings are the
reference's (:func:`reference_landings`, one per step), not the simulated foot's contact
onsets: a simulated foot also touches down when it bounces or brushes the floor under
a reference foot hovering a few millimetres above it (``extra_touchdowns``).
Ball-joint limits are off (the reference decides poses, as in kinematic playback).

The reference is first **re-grounded** (``reground``): shifted vertically by one
constant so that the median over frames of the body's lowest point (the
humanoid's own feet, not the source skeleton's toe markers) is on the floor; a
retargeted clip whose feet hover or sink a few centimetres would otherwise make
the body drop or be pushed up for the whole clip. The shift is reported
(``reference_shift_mm``) and the tracking errors are against the shifted
reference. Then its stance feet are planted on the floor frame by frame
(:func:`plant_stance_feet`; reported as ``plant_root_max_mm`` / ``plant_foot_max_mm``): a
retargeted clip's stance feet hover over it or sink into it where the source's legs and
floor differ from the humanoid's (CMU 131_01: both reference feet more than 5 mm up in 36 %
of the frames, a landing foot 55 mm down; 5 % and 11 mm once planted), which the body
would fall through, or be stopped from, at the speed the reference drives it. Then heels
that the reference glides along the floor faster than
``glide_speed`` are lifted clear by pitching the foot toe-down
(:func:`clear_gliding_heels`; reported as ``heel_lift_frames`` / ``heel_lift_max_deg``):
the Bandai walk's source slides each landing heel 20–25 cm over the floor at up to
3.6 m/s (its ankle reaches stance height while still moving at 3 m/s), which a floor
with friction cannot do; the simulated heel caught at the first touch, the foot landed
short of the reference's footprint and the body fell. Ground truth in physics mode is
the simulated body (what the sensors saw), not the reference:
:meth:`PhysicsPlayback.simulated_motion` (``totalcap generate --physics`` writes it as
the sequence's BVH, and the simulated joint positions as its ground truth).

Failure: a motion that cannot be tracked (a backflip, a flying root) raises
:class:`PhysicsTrackingError` with the frame and the reason: the root more than
``fall_height_m`` above or below the reference, more than ``3 fall_height_m``
away, or its orientation more than ``max_root_angle_deg`` off (the capped residual
cannot carry a body the floor does not).

Conventions: metres, seconds, Z up, quaternions w x y z (:mod:`totalcap.sim.core.conventions`).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Iterator

import mujoco
import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.optimize import nnls

from totalcap.sim.core import conventions as cv
from totalcap.sim.studio.humanoid import Humanoid
from totalcap.sim.core.motion import Motion
from totalcap.sim.studio.playback import (
    differentiate_qpos,
    foot_points,
    foot_skate,
    geom_lowest_z,
    ground_penetration,
    kinematic_trajectory,
)


CONTACT_HEIGHT_M = 0.01
"""A simulated foot point this close to the floor (m) counts as on it for ``foot_skate_mm``."""


class PhysicsTrackingError(RuntimeError):
    """The physics controller cannot follow the motion (the message says where and why)."""


@dataclass
class PhysicsConfig:
    """Parameters of the physics playback (saved in the dataset manifest).

    Attributes:
        substeps: physics steps per motion frame (timestep = 1 / (fps · substeps)); None:
            the fewest that make the timestep at most ``max_timestep`` (48 at 60 fps).
        max_timestep: s, for ``substeps = None``: 1/2880 s, a seventh of the 2 ms contact time
            constant (at 1/960 s, twice the timestep, the landings' readings depended on it).
        max_control_timestep: the controller runs every ``floor(max_control_timestep /
            timestep)`` substeps (3 at the defaults: 960 Hz) and its torques are held in
            between (it costs several times a MuJoCo step).
        frequency_hz, damping: PD gains as a natural frequency and damping ratio in
            acceleration space (``Kp = ω²``, ``Kd = 2ζω``): 8 Hz, critically damped.
        friction: floor friction coefficient used by MuJoCo (elliptic cone); the
            planner uses ``planning_friction`` (smaller, to stay inside the real cone).
        impratio: MuJoCo's frictional-to-normal impedance ratio (> 1: less creep).
        torsional_friction: MuJoCo torsional friction (m; contacts get ``condim`` 4): a point
            contact stands for the sole's contact patch, which resists turning about the
            normal — ``(2/3) μ r`` for a disc of radius r ≈ 4.5 cm. Without it a stance foot
            on one contact point spun about it, its toe sweeping 2–6 cm per step.
        contact_timeconst: MuJoCo contact ``solref`` time constant, s (raised to
            2 timesteps if smaller): stiff, so the floor stops a heel in a few ms.
        release_speed, release_height: a contact point that the reference (the point carried
            by its body into the reference pose) moves up faster than this (m/s) or has higher
            than this above the floor (m) is released (heel off, toe off, a step); the others
            are held (no slide, no push).
        support_gap: sole vertices lower than this (m) may carry planned load (0: only those
            in the floor, see the module docstring).
        regularization: ε of the contact-force plan, N² per unit weight.
        residual_force_cap: the applied residual force is at most this × body weight
            (0.4: less than the weight, so it never holds a body up; with 0.25 a fast walk
            of a tall subject, e.g. the 1.95 m tall_slim shape on the procedural walking3 of
            seed 7 at 1.48 m/s, hit the cap for tens of frames in push-off, the PD error grew
            into requests of 2–9 kN, tracking drifted to 17 mm, and the same walk played from
            a BVH fell; with 0.4 walking1 and walking3 track at 1 mm and the mean residual is
            lower, 79–86 N instead of 87–100 N).
        residual_torque_cap: the applied residual torque is at most this × weight × 1 m.
        reground: shift the reference vertically so its feet stand on the floor
            (see the module docstring).
        plant_feet: put the reference's stance feet on the floor, frame by frame
            (:func:`plant_stance_feet`: the root's height, and the leg of a stance foot lower
            than the other's).
        glide_speed: reference heels on the floor moving horizontally faster than this (m/s)
            are lifted clear (:func:`clear_gliding_heels`; 0 = off). Real heels touch down
            at well under 1 m/s.
        hold_orientation: a body held at one contact point keeps its desired angular
            acceleration (see the module docstring).
        root_weight: the metric of that contact-consistency correction is the mass matrix
            with the root's 6 diagonal entries raised by this factor (times themselves), so
            the correction goes to the limbs (the stance leg bends or extends at the floor)
            rather than to the body; 0: the plain kinetic-energy metric, under which a single
            held toe point took the root's vertical correction away in single support and the
            body sank up to 4 cm behind the reference (the Bandai walk, as resampled by slerp
            then: 11.2 mm tracking and 28 airborne frames; 3.7 mm and 5 with 10).
        fall_height_m: the root further than this from the reference height = a fall.
        max_root_angle_deg: the root orientation further than this from the
            reference = lost.
    """

    substeps: int | None = None
    max_timestep: float = 1.0 / 2880.0
    max_control_timestep: float = 1.0 / 960.0
    frequency_hz: float = 8.0
    damping: float = 1.0
    friction: float = 1.0
    planning_friction: float = 0.7
    impratio: float = 10.0
    torsional_friction: float = 0.03
    contact_timeconst: float = 0.002
    release_speed: float = 0.05
    release_height: float = 0.03
    support_gap: float = 0.0
    regularization: float = 1e-4
    residual_force_cap: float = 0.4
    residual_torque_cap: float = 0.4
    reground: bool = True
    plant_feet: bool = True
    glide_speed: float = 1.0
    hold_orientation: bool = True
    root_weight: float = 10.0
    fall_height_m: float = 0.10
    max_root_angle_deg: float = 60.0

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class PhysicsLog:
    """Per-frame records of a physics playback (all lists of length T once done).

    Attributes:
        residual_force_n, residual_torque_nm: magnitude of the applied root residual
            force (N) and torque (N m), mean over the frame's substeps.
        requested_force_n: magnitude of the residual force the controller asked for
            before the cap, N.
        root_height_error_m: simulated − reference root height, m.
        joint_error_m: mean joint position error against the reference, m.
        penetration_m: deepest body point below the floor, m.
        foot_points: ``(4, 3)`` heel/toe sole points per frame (:func:`totalcap.sim.studio.playback.foot_points`), m.
        foot_contact: ``(2,)`` bool per frame: the left, right foot touches the floor.
        reference_foot_low_m: ``(2,)`` per frame: the lowest point of the left, right foot in
            the pose of the reference tracked (re-grounded, feet planted, heels cleared), m
            above the floor (:func:`reference_landings`).
        qpos: ``(nq,)`` simulated MuJoCo ``qpos`` per frame (:meth:`PhysicsPlayback.simulated_motion`).
        reference_shift_m: the constant vertical shift applied to the reference, m.
        heel_lift_frames, heel_lift_max_deg: frames of the reference whose feet
            :func:`clear_gliding_heels` pitched, and the largest angle, degrees.
        plant_root_max_mm, plant_foot_max_mm: the largest vertical shift
            :func:`plant_stance_feet` gave the reference's root and a stance foot, mm.
    """

    residual_force_n: list = field(default_factory=list)
    residual_torque_nm: list = field(default_factory=list)
    requested_force_n: list = field(default_factory=list)
    root_height_error_m: list = field(default_factory=list)
    joint_error_m: list = field(default_factory=list)
    penetration_m: list = field(default_factory=list)
    foot_points: list = field(default_factory=list)
    foot_contact: list = field(default_factory=list)
    reference_foot_low_m: list = field(default_factory=list)
    qpos: list = field(default_factory=list)
    reference_shift_m: float = 0.0
    heel_lift_frames: int = 0
    heel_lift_max_deg: float = 0.0
    plant_root_max_mm: float = 0.0
    plant_foot_max_mm: float = 0.0

    def summary(self, fps: float, fall_height_m: float = 0.10) -> dict:
        """The keys ``inspect --physics`` reports (mm and N): ``tracking_error_mm`` (mean),
        ``tracking_error_max_mm`` (worst frame), ``fell``, ``foot_skate_mm``,
        ``ground_penetration_max_mm``, ``residual_force_mean_n``, ``residual_force_max_n``,
        ``residual_torque_mean_nm``, ``reference_shift_mm``, ``heel_lift_frames``,
        ``heel_lift_max_deg``, ``plant_root_max_mm``, ``plant_foot_max_mm``, ``landings`` (the
        reference's, :func:`reference_landings`, both feet), ``extra_touchdowns`` (simulated foot
        touchdowns, :func:`touchdowns`, outside every landing's window, :func:`landing_windows`: a
        foot bouncing, or brushing the floor while the reference's stays above it),
        ``airborne_frames`` (neither simulated foot touches the floor), ``frames``.

        ``foot_skate_mm`` is :func:`totalcap.sim.studio.playback.foot_skate` with a heel/toe point in contact
        when its foot touches the floor in the simulation and the point is within
        :data:`CONTACT_HEIGHT_M` of it (and slow vertically): the horizontal slide of stance
        points. The kinematic heuristic (3 cm, no contact flags) also counts a swing toe or
        heel passing 0.5–3 cm over the floor: 18 mm of "skate" on a procedural walk whose
        stance feet do not move at all, and 20 cm phases of a swing heel skimming the floor
        at 3–4 m/s on the CMU walk."""
        fp = np.array(self.foot_points) if self.foot_points else np.zeros((0, 4, 3))
        touch = np.repeat(np.array(self.foot_contact, bool).reshape(-1, 2), 2, axis=1)   # FOOT_POINTS order
        def mean(x):
            return float(np.mean(x)) if len(x) else 0.0
        return {
            "tracking_error_mm": mean(self.joint_error_m) * 1000.0,
            "tracking_error_max_mm": float(np.max(self.joint_error_m, initial=0.0) * 1000.0),
            "fell": bool(np.max(np.abs(self.root_height_error_m), initial=0.0) > fall_height_m),
            "foot_skate_mm": float(foot_skate(fp, fps, height_tol=CONTACT_HEIGHT_M, touching=touch))
                             if len(fp) >= 2 else 0.0,
            "ground_penetration_max_mm": float(np.max(self.penetration_m, initial=0.0) * 1000.0),
            "residual_force_mean_n": mean(self.residual_force_n),
            "residual_force_max_n": float(np.max(self.residual_force_n, initial=0.0)),
            "residual_torque_mean_nm": mean(self.residual_torque_nm),
            "reference_shift_mm": float(self.reference_shift_m * 1000.0),
            "heel_lift_frames": int(self.heel_lift_frames),
            "heel_lift_max_deg": float(self.heel_lift_max_deg),
            "plant_root_max_mm": float(self.plant_root_max_mm),
            "plant_foot_max_mm": float(self.plant_foot_max_mm),
            **self._landing_counts(),
            "frames": len(self.joint_error_m),
        }

    def landing_windows(self) -> list[list[tuple[int, int]]]:
        """Per foot (left, right), the :func:`landing_windows` of the reference's landings."""
        low = np.array(self.reference_foot_low_m, float).reshape(-1, 2)
        c = np.array(self.foot_contact, bool).reshape(-1, 2)
        return [landing_windows(reference_landings(low[:, f]), c[:, f]) for f in (0, 1)]

    def _landing_counts(self) -> dict:
        c = np.array(self.foot_contact, bool).reshape(-1, 2)
        wins = self.landing_windows()
        extra = sum(int(not any(a <= i < b for a, b in wins[f])) for f in (0, 1) for i in touchdowns(c[:, f]))
        return {"landings": sum(len(w) for w in wins), "extra_touchdowns": extra,
                "airborne_frames": int(np.count_nonzero(~c.any(axis=1)))}

    def per_frame(self) -> dict:
        """Per-frame residuals for a manifest: ``{'residual_force_n': [...], 'residual_torque_nm': [...]}``
        (rounded to 0.01)."""
        return {"residual_force_n": [round(float(x), 2) for x in self.residual_force_n],
                "residual_torque_nm": [round(float(x), 2) for x in self.residual_torque_nm]}


def reference_floor_shift(humanoid: Humanoid, qpos: np.ndarray) -> float:
    """Vertical shift (m) that puts the median over frames of the humanoid's lowest body
    point on the floor z = 0, for the trajectory ``qpos (T, nq)``."""
    m = humanoid.model
    d = mujoco.MjData(m)
    low = np.empty(len(qpos))
    geoms = list(humanoid.body_geom_ids)
    for i, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        low[i] = geom_lowest_z(m, d, geoms).min()
    return -float(np.median(low)) if len(low) else 0.0


def _body_mesh_vertices(humanoid: Humanoid, name: str) -> np.ndarray:
    """``(n, 3)`` the mesh vertices of body ``name``'s geoms in the body frame, m."""
    m = humanoid.model
    b = humanoid.body_ids[name]
    verts = []
    for g in humanoid.body_geom_ids:
        if int(m.geom_bodyid[g]) != b or m.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
            continue
        a = m.mesh_vertadr[m.geom_dataid[g]]
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, m.geom_quat[g])
        verts.append(m.geom_pos[g] + np.asarray(m.mesh_vert[a:a + m.mesh_vertnum[m.geom_dataid[g]]], float)
                     @ R.reshape(3, 3).T)
    return np.vstack(verts) if verts else np.zeros((0, 3))


def _two_bone(m: mujoco.MjModel, d: mujoco.MjData, hb: int, kb: int, ab: int, hq: int, kq: int,
              target: np.ndarray) -> None:
    """Move the ankle (body ``ab``) of the leg hip ``hb`` – knee ``kb`` to ``target`` (world, m),
    analytically: the knee flexes about its own y axis (the lateral axis of the world-aligned
    rest frame; positive = the shank swings back) to the hip–target distance (law of cosines,
    within reach), then the hip turns the leg onto the target by the least rotation. Changes
    ``d.qpos`` (the hip and knee ball joints at ``hq``, ``kq``) and runs ``mj_kinematics``."""
    H, K, A = d.xpos[hb].copy(), d.xpos[kb].copy(), d.xpos[ab].copy()
    l1, l2 = np.linalg.norm(K - H), np.linalg.norm(A - K)
    dist = np.clip(np.linalg.norm(target - H), abs(l1 - l2) + 1e-4, l1 + l2 - 1e-4)
    cur = np.arccos(np.clip(np.dot(H - K, A - K) / (l1 * l2), -1.0, 1.0))        # interior knee angle
    want = np.arccos(np.clip((l1 * l1 + l2 * l2 - dist * dist) / (2 * l1 * l2), -1.0, 1.0))
    flex = cur - want
    d.qpos[kq:kq + 4] = cv.quat_mul(d.qpos[kq:kq + 4],
                                    cv.axis_angle_to_quat(np.array([0.0, 1.0, 0.0]), flex))
    mujoco.mj_kinematics(m, d)
    a, b = d.xpos[ab] - H, target - H
    axis = np.cross(a, b)
    n = np.linalg.norm(axis)
    if n > 1e-12:
        ang = np.arctan2(n, np.dot(a, b))
        turn = cv.axis_angle_to_quat(axis / n, ang)                  # world rotation, a -> b
        hip_world = cv.quat_mul(turn, d.xquat[hb])
        parent = d.xquat[int(m.body_parentid[hb])]
        d.qpos[hq:hq + 4] = cv.quat_mul(cv.quat_conj(parent), hip_world)
        mujoco.mj_kinematics(m, d)


def plant_stance_feet(humanoid: Humanoid, qpos: np.ndarray, fps: float, stance_height: float = 0.03,
                      stance_speed: float = 0.3, smooth_s: float = 0.05, max_shift: float = 0.08,
                      iterations: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Put the reference's stance feet on the floor z = 0; returns ``(root (T,), feet (T, 2))``,
    the vertical shifts (m) applied to the root and to the left, right foot (``qpos (T, nq)``
    is changed in place).

    A retargeted clip's stance feet hover over the floor or sink into it by a few centimetres
    where the source's legs and floor differ from the humanoid's (CMU 131_01 on the default
    humanoid: a stance foot 25 mm up in single support, another 55 mm down after a landing;
    the recording's floor also drifts). Played through physics, a hovering stance leaves the
    body in free fall (both feet off the floor: 10 % of that clip's frames, unplanted) and it
    lands hard;
    a sinking foot is stopped by the floor at the speed the reference drove it down. Here a
    foot is in stance where its lowest point is below ``stance_height`` (m) and moves slower
    than ``stance_speed`` (m/s). Per frame with a stance foot, the root
    moves vertically so that the highest stance foot touches the floor (interpolated across
    frames without one, so a jump or a flight phase keeps its height profile), and every
    other stance foot is raised by shortening its leg (the knee flexed to the hip–ankle
    distance and the hip turned onto the target, analytically, then hip and knee flexion
    refined by ``iterations`` damped least-squares steps on the foot's position), and the ankle
    restores the foot's orientation. Both shifts are smoothed over ``smooth_s`` (Gaussian
    σ, s) and capped at ``max_shift`` (m). A foot in the air is carried by the root shift
    only.
    """
    m = humanoid.model
    d = mujoco.MjData(m)
    T = len(qpos)
    root_shift, foot_shift = np.zeros(T), np.zeros((T, 2))
    if T < 3:
        return root_shift, foot_shift
    fb = [humanoid.body_ids[n] for n in ("LeftFoot", "RightFoot")]
    geoms = [[g for g in humanoid.body_geom_ids if int(m.geom_bodyid[g]) == b] for b in fb]
    z = np.empty((T, 2))                                 # each foot's lowest point, m
    xy = np.empty((T, 2, 2))                             # and its body origin, horizontally
    for i in range(T):
        d.qpos[:] = qpos[i]
        mujoco.mj_kinematics(m, d)
        z[i] = [geom_lowest_z(m, d, g).min() for g in geoms]
        xy[i] = d.xpos[fb, :2]
    speed = np.linalg.norm(np.gradient(xy, 1.0 / fps, axis=0), axis=-1)           # (T, 2)
    speed = np.hypot(speed, np.gradient(z, 1.0 / fps, axis=0))                      # and vertically
    stance = (z < stance_height) & (speed < stance_speed)
    sigma = max(smooth_s * fps, 1e-6)
    any_st = stance.any(axis=1)
    if not any_st.any():
        return root_shift, foot_shift
    top = np.where(stance, z, -np.inf).max(axis=1)                                # highest stance foot
    idx = np.flatnonzero(any_st)
    root_shift = np.clip(gaussian_filter1d(np.interp(np.arange(T), idx, -top[idx]), sigma, mode="nearest"),
                         -max_shift, max_shift)
    qpos[:, 2] += root_shift
    zr = z + root_shift[:, None]
    foot_shift = np.clip(gaussian_filter1d(np.where(stance, -zr, 0.0), sigma, axis=0, mode="nearest"),
                         -max_shift, max_shift)
    foot_shift[np.abs(foot_shift) < 1e-4] = 0.0
    for f, side in enumerate(("Left", "Right")):
        hip, knee, ankle = (m.joint(f"{side}{j}") for j in ("UpLeg", "Leg", "Foot"))
        hb, kb = int(m.jnt_bodyid[hip.id]), int(m.jnt_bodyid[knee.id])
        hq, kq, aq = (int(j.qposadr[0]) for j in (hip, knee, ankle))
        cols = [int(hip.dofadr[0]) + k for k in range(3)] + [int(knee.dofadr[0]) + 1]   # knee: flexion (y)
        jp = np.zeros((3, m.nv))
        dq = np.zeros(m.nv)
        for i in np.flatnonzero(foot_shift[:, f]):
            d.qpos[:] = qpos[i]
            mujoco.mj_kinematics(m, d)
            target = d.xpos[fb[f]] + [0.0, 0.0, foot_shift[i, f]]
            quat = d.xquat[fb[f]].copy()
            _two_bone(m, d, hb, kb, fb[f], hq, kq, target)
            for _ in range(iterations):          # refine (the leg is bent now: no singularity)
                e = target - d.xpos[fb[f]]
                if np.linalg.norm(e) < 1e-5:
                    break
                mujoco.mj_jacBody(m, d, jp, None, fb[f])
                J = jp[:, cols]
                dq[:] = 0.0
                dq[cols] = J.T @ np.linalg.solve(J @ J.T + 1e-6 * np.eye(3), e)
                mujoco.mj_integratePos(m, d.qpos, dq, 1.0)
                mujoco.mj_kinematics(m, d)
            d.qpos[aq:aq + 4] = cv.quat_mul(cv.quat_conj(d.xquat[kb]), quat)     # the foot's orientation back
            qpos[i] = d.qpos
    return root_shift, foot_shift


def clear_gliding_heels(humanoid: Humanoid, qpos: np.ndarray, fps: float, glide_speed: float,
                        clearance: float = 0.003, max_pitch: float = np.deg2rad(25.0)) -> np.ndarray:
    """Pitch the reference's feet toe-down where their heel glides along the floor; returns
    the angles ``(T, 2)`` (rad) applied to the left, right foot (``qpos (T, nq)`` is changed
    in place).

    A heel that the reference has within ``clearance`` (m) of the floor z = 0 while it moves
    horizontally faster than ``glide_speed`` (m/s) cannot happen on a floor with friction
    (real heels touch down at well under 1 m/s and stop within a few cm): the simulated heel
    would catch at the first touch and the foot land short of the reference's footprint.
    Such frames get the foot turned about its own lateral (y) axis, toe down, by the least
    angle (in 1° steps up to ``max_pitch``) that lifts the whole foot to ``clearance`` (a
    foot that no such angle clears, e.g. a flat one sliding, is left alone: the held
    contacts deal with it); the angles are spread over ±3 frames and smoothed, so that the
    finite-difference accelerations stay small. The heel then comes down when the reference
    has slowed it, with the speed it has by then: a heel strike.
    """
    m = humanoid.model
    d = mujoco.MjData(m)
    T = len(qpos)
    out = np.zeros((T, 2))
    if T < 3 or glide_speed <= 0:
        return out
    angles = np.deg2rad(np.arange(1.0, np.rad2deg(max_pitch) + 0.5))
    c, s = np.cos(angles), np.sin(angles)
    Ry = np.zeros((len(angles), 3, 3))                 # rotations about y by each angle (toe down)
    Ry[:, 0, 0], Ry[:, 0, 2], Ry[:, 1, 1], Ry[:, 2, 0], Ry[:, 2, 2] = c, s, 1.0, -s, c
    for f, name in enumerate(("LeftFoot", "RightFoot")):
        b = humanoid.body_ids[name]
        V = _body_mesh_vertices(humanoid, name)
        rear = V[:, 0] < 0.0
        if not rear.any():
            continue
        W = np.empty((T, len(V), 3))
        Rb = np.empty((T, 3, 3))
        for i in range(T):
            d.qpos[:] = qpos[i]
            mujoco.mj_kinematics(m, d)
            Rb[i] = d.xmat[b].reshape(3, 3)
            W[i] = d.xpos[b] + V @ Rb[i].T
        low = np.flatnonzero(rear)[np.argmin(W[:, rear, 2], axis=1)]
        z = W[np.arange(T), low, 2]
        v = np.linalg.norm(np.gradient(W[..., :2], 1.0 / fps, axis=0), axis=-1)[np.arange(T), low]
        beta = np.zeros(T)
        for i in np.flatnonzero((z < clearance) & (v > glide_speed)):
            base = W[i, 0, 2] - (Rb[i] @ V[0])[2]             # the body origin's height
            lows = base + np.einsum("ij,akj,k->ai", V, Ry, Rb[i][2]).min(axis=1)   # whole sole
            ok = np.flatnonzero(lows >= clearance)
            beta[i] = angles[ok[0]] if len(ok) else 0.0       # a flat gliding foot: left to the contacts
        if not beta.any():
            continue
        k = 3       # spread (running max over ±k frames), then smooth (moving average)
        beta = np.lib.stride_tricks.sliding_window_view(np.pad(beta, k, mode="edge"), 2 * k + 1).max(axis=1)
        beta = np.convolve(np.pad(beta, k, mode="edge"), np.ones(2 * k + 1) / (2 * k + 1), mode="valid")
        adr = int(m.jnt_qposadr[m.joint(name).id])
        rot = np.stack([np.cos(beta / 2), np.zeros(T), np.sin(beta / 2), np.zeros(T)], axis=1)
        qpos[:, adr:adr + 4] = cv.quat_mul(qpos[:, adr:adr + 4], rot)
        out[:, f] = beta
    return out


class PhysicsPlayback:
    """Stream a motion through the physics simulation; iterate for ``(i, data)``.

    ``data`` is a separate ``MjData`` holding the simulated state at frame ``i``'s
    time (``time = i / fps``) with ``mj_forward`` evaluated there and the
    accelerometers averaged (see the module docstring); it is reused every frame,
    copy what you keep. ``log`` holds the per-frame residuals and tracking errors.
    The same ``(i, data)`` protocol as :func:`totalcap.sim.studio.playback.iter_playback`.

    The humanoid's model is changed in place (timestep, contact and friction
    parameters, dense Jacobians, no joint limits): give the physics playback its own
    :class:`~totalcap.sim.studio.humanoid.Humanoid` (``compile_humanoid`` again).
    """

    def __init__(self, humanoid: Humanoid, motion: Motion, cfg: PhysicsConfig | None = None,
                 record_substeps: bool = False):
        self.h = humanoid
        self.motion = motion
        self.cfg = cfg = cfg or PhysicsConfig()
        self.log = PhysicsLog()
        self.record_substeps = record_substeps
        self._substep_acc: list[np.ndarray] = []
        m = humanoid.model
        self.fps = float(motion.fps)
        self.substeps = cfg.substeps or max(1, int(np.ceil(1.0 / (self.fps * cfg.max_timestep) - 1e-9)))
        m.opt.timestep = dt = 1.0 / (self.fps * self.substeps)
        self.control_every = max(1, int(np.floor(cfg.max_control_timestep / dt + 1e-9)))
        m.opt.jacobian = mujoco.mjtJacobian.mjJAC_DENSE
        m.opt.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        m.opt.impratio = cfg.impratio
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_LIMIT)
        m.geom_friction[:, 0] = cfg.friction
        if cfg.torsional_friction > 0:
            m.geom_condim[:] = 4
            m.geom_friction[:, 1] = cfg.torsional_friction
        m.geom_solref[:, 0] = max(cfg.contact_timeconst, 2.0 * dt)
        m.geom_solref[:, 1] = 1.0
        self.qpos_ref, self.qvel_ref, self.qacc_ref = kinematic_trajectory(humanoid, motion)
        if cfg.reground and len(self.qpos_ref):
            self.log.reference_shift_m = reference_floor_shift(humanoid, self.qpos_ref)
            self.qpos_ref[:, 2] += self.log.reference_shift_m
        changed = False
        if cfg.plant_feet and len(self.qpos_ref):
            root, feet = plant_stance_feet(humanoid, self.qpos_ref, self.fps)
            self.log.plant_root_max_mm = float(np.max(np.abs(root), initial=0.0) * 1000.0)
            self.log.plant_foot_max_mm = float(np.max(np.abs(feet), initial=0.0) * 1000.0)
            changed = True
        if cfg.glide_speed > 0 and len(self.qpos_ref):
            pitch = clear_gliding_heels(humanoid, self.qpos_ref, self.fps, cfg.glide_speed)
            self.log.heel_lift_frames = int(np.count_nonzero(pitch.max(axis=1) > 0))
            self.log.heel_lift_max_deg = float(np.rad2deg(pitch.max(initial=0.0)))
            changed = True
        if changed:
            self.qvel_ref, self.qacc_ref = differentiate_qpos(m, self.qpos_ref, 1.0 / self.fps)
        acc_keys = [k for k in humanoid.sensor_adr if k[1] == "acc"]
        self.acc_adr = np.concatenate([np.arange(m.nsensordata)[humanoid.sensor_adr[k]] for k in acc_keys])
        self._acc_sensor = [k[0] for k in acc_keys]     # sensor of each 3 columns of acc_adr
        self.weight = float(np.sum(m.body_mass) * np.linalg.norm(m.opt.gravity))
        w = 2 * np.pi * cfg.frequency_hz
        self.kp, self.kd = w * w, 2 * cfg.damping * w
        self._eps = np.sqrt(cfg.regularization)
        self._is_body_geom = np.zeros(m.ngeom, bool)
        self._is_body_geom[list(humanoid.body_geom_ids)] = True
        self._ref = mujoco.MjData(m)
        self._jp, self._jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        self._M = np.zeros((m.nv, m.nv))
        self._W = np.zeros((m.nv, m.nv))
        self._foot_geoms = [{g for g in humanoid.body_geom_ids if int(m.geom_bodyid[g]) == humanoid.body_ids[f]}
                            for f in ("LeftFoot", "RightFoot")]
        self._foot_geom_list = [sorted(g) for g in self._foot_geoms]
        self._mesh_geoms_of: dict[int, list[int]] = {}
        self._mesh_vert: dict[int, np.ndarray] = {}
        for g in humanoid.body_geom_ids:
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
                mid = m.geom_dataid[g]
                a = m.mesh_vertadr[mid]
                self._mesh_vert[g] = np.array(m.mesh_vert[a:a + m.mesh_vertnum[mid]], float)
                self._mesh_geoms_of.setdefault(int(m.geom_bodyid[g]), []).append(int(g))

    # -- the controller --------------------------------------------------------
    def _reference(self, i: int, alpha: float):
        """Reference (qpos, qvel, qacc) at time (i + alpha) / fps."""
        m = self.h.model
        T = len(self.qpos_ref)
        j = min(i + 1, T - 1)
        q = self.qpos_ref[i].copy()
        if alpha > 0 and j != i:
            v = np.zeros(m.nv)
            mujoco.mj_differentiatePos(m, v, 1.0 / self.fps, self.qpos_ref[i], self.qpos_ref[j])
            mujoco.mj_integratePos(m, q, v, alpha / self.fps)
        qv = (1 - alpha) * self.qvel_ref[i] + alpha * self.qvel_ref[j]
        qa = (1 - alpha) * self.qacc_ref[i] + alpha * self.qacc_ref[j]
        return q, qv, qa

    def _contact_jacobians(self, d: mujoco.MjData):
        """``(Jn, Jt1, Jt2, P, B)``: normal and tangential Jacobians ``(K, nv)`` of the K
        contact points in their contact frames (normal pointing out of the floor), read
        from MuJoCo's own constraint rows (elliptic cone: normal, then two tangents), their
        world positions ``(K, 3)`` m and the body ids ``(K,)`` they are on."""
        m = self.h.model
        K = d.ncon
        if K == 0:
            z = np.zeros((0, m.nv))
            return z, z, z, np.zeros((0, 3)), np.zeros(0, int)
        J = d.efc_J.reshape(d.nefc, m.nv)
        adr = np.asarray(d.contact.efc_address[:K])
        ok = adr >= 0
        adr = adr[ok]
        geoms = np.asarray(d.contact.geom[:K]).reshape(K, 2)[ok]
        geom = np.where(self._is_body_geom[geoms[:, 1]], geoms[:, 1], geoms[:, 0])
        return (J[adr], J[adr + 1], J[adr + 2], np.asarray(d.contact.pos[:K]).reshape(K, 3)[ok],
                np.asarray(m.geom_bodyid[geom], int))

    def _held(self, d: mujoco.MjData, P: np.ndarray, B: np.ndarray, v_ref: np.ndarray) -> np.ndarray:
        """Which points ``P (n, 3)`` (world, m) on bodies ``B (n,)`` stay held: those the
        reference has lower than ``release_height`` and not moving up faster than
        ``release_speed`` (each point carried by its body into the reference pose,
        ``self._ref``, evaluated by :meth:`_control`). When none would be held, all those the
        reference has that low are: the last support is not let go (a toe off before the
        other heel is down in the simulation)."""
        if not len(P):
            return np.zeros(0, bool)
        r = self._ref
        z = np.empty(len(P))
        vz = np.empty(len(P))
        for b in np.unique(B):
            k = B == b
            R, Rr = d.xmat[b].reshape(3, 3), r.xmat[b].reshape(3, 3)
            pr = r.xpos[b] + (P[k] - d.xpos[b]) @ R @ Rr.T      # the points in the reference pose
            mujoco.mj_jacBody(self.h.model, r, self._jp, self._jr, b)
            v, w = self._jp @ v_ref, self._jr @ v_ref
            z[k] = pr[:, 2]
            rel = pr - r.xpos[b]
            vz[k] = v[2] + w[0] * rel[:, 1] - w[1] * rel[:, 0]         # (v + ω × r)_z
        near = z < self.cfg.release_height
        held = near & (vz < self.cfg.release_speed)
        return held if held.any() else near

    def _support_jacobians(self, d: mujoco.MjData, bodies) -> tuple:
        """``(Sn, St1, St2, P, B)``: world z, x, y Jacobians ``(n, nv)``, world positions
        ``(n, 3)`` (m) and body ids ``(n,)`` of the sole points that may carry load:
        the mesh vertices lower than ``support_gap`` on ``bodies`` (those with a held
        contact): MuJoCo may report fewer contacts than the vertices a foot has in the floor."""
        m = self.h.model
        bodies = sorted({int(b) for b in bodies})
        rows = []
        jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        for b in bodies:
            pts = []
            for g in self._mesh_geoms_of.get(b, ()):
                V = self._mesh_vert[g]
                W = d.geom_xpos[g] + V @ d.geom_xmat[g].reshape(3, 3).T
                pts.append(W[W[:, 2] < self.cfg.support_gap])
            if not pts or not sum(len(p) for p in pts):
                continue
            P = np.vstack(pts)
            o = d.xpos[b]
            mujoco.mj_jac(m, d, jacp, jacr, o, b)
            r = P - o                                          # (n, 3)
            # J_p = J_o - [r]x J_r, rows x, y, z
            Jx = jacp[0] - (r[:, 1:2] * jacr[2] - r[:, 2:3] * jacr[1])
            Jy = jacp[1] - (r[:, 2:3] * jacr[0] - r[:, 0:1] * jacr[2])
            Jz = jacp[2] - (r[:, 0:1] * jacr[1] - r[:, 1:2] * jacr[0])
            rows.append((Jz, Jx, Jy, P, np.full(len(P), b)))
        if not rows:
            z = np.zeros((0, m.nv))
            return z, z, z, np.zeros((0, 3)), np.zeros(0, int)
        return tuple(np.concatenate([r_[k] for r_ in rows]) for k in range(5))

    def _control(self, d: mujoco.MjData, q_ref, v_ref, a_ref) -> tuple[np.ndarray, float]:
        """Generalised force to apply (root residual in [:6]) and the requested residual force, N."""
        m = self.h.model
        cfg = self.cfg
        dq = np.zeros(m.nv)
        mujoco.mj_differentiatePos(m, dq, 1.0, d.qpos, q_ref)
        qacc = a_ref + self.kp * dq + self.kd * (v_ref - d.qvel)
        self._ref.qpos[:] = q_ref
        mujoco.mj_kinematics(m, self._ref)
        mujoco.mj_comPos(m, self._ref)
        Jn, Jt1, Jt2, P, B = self._contact_jacobians(d)
        held = self._held(d, P, B, v_ref)
        Jn, Jt1, Jt2, B = Jn[held], Jt1[held], Jt2[held], B[held]
        k = len(Jn)
        if k:
            # held contacts: no acceleration into or along the floor, their velocity damped
            # (a body held at one point keeps its desired angular acceleration: the least-energy
            # correction would otherwise spin the light foot about that point)
            J = np.vstack([Jn, Jt1, Jt2])
            rhs = -self.kd * (J @ d.qvel)
            if cfg.hold_orientation:
                one = [b for b in np.unique(B) if np.count_nonzero(B == b) == 1]
                for b in one:
                    mujoco.mj_jacBody(m, d, self._jp, self._jr, b)
                    J = np.vstack([J, self._jr])
                    rhs = np.concatenate([rhs, self._jr @ qacc])
            if cfg.root_weight > 0:
                W = self._W
                mujoco.mj_fullM(m, d, W)
                W[np.arange(6), np.arange(6)] *= 1.0 + cfg.root_weight          # the root weighted up
                MiJ = np.linalg.solve(W, J.T).T                             # rows of W⁻¹ Jᵀ
            else:
                MiJ = np.zeros_like(J)
                mujoco.mj_solveM(m, d, MiJ, J)                       # rows of M⁻¹ Jᵀ
            G = J @ MiJ.T
            G[np.diag_indices_from(G)] += 1e-6 * (np.trace(G) / len(G) + 1e-9)
            qacc = qacc - MiJ.T @ np.linalg.solve(G, J @ qacc - rhs)
        b = np.zeros(m.nv)
        mujoco.mj_mulM(m, d, b, qacc)
        b += d.qfrc_bias - d.qfrc_passive
        out = b.copy()
        if k:
            # planned contact forces: at the held contacts and under the soles that touch
            mu = cfg.planning_friction
            Sn, St1, St2, P, SB = self._support_jacobians(d, B)
            keep = self._held(d, P, SB, v_ref)
            Sn, St1, St2 = (np.vstack([x, y[keep]]) for x, y in ((Jn, Sn), (Jt1, St1), (Jt2, St2)))
            A = np.vstack([Sn + mu * St1, Sn - mu * St1, Sn + mu * St2, Sn - mu * St2]).T   # (nv, 4n)
            lhs = np.vstack([A[:6], self._eps * np.eye(A.shape[1])])
            rhs = np.concatenate([b[:6], np.zeros(A.shape[1])])
            lam, _ = nnls(lhs, rhs, maxiter=50 * A.shape[1])
            out -= A @ lam
        requested = float(np.linalg.norm(out[:3]))
        r = out[:6].copy()
        fcap = cfg.residual_force_cap * self.weight
        tcap = cfg.residual_torque_cap * self.weight
        if requested > fcap:
            r[:3] *= fcap / requested
        tn = float(np.linalg.norm(r[3:6]))
        if tn > tcap:
            r[3:6] *= tcap / tn
        if not np.array_equal(r, out[:6]):
            # the root will not get the acceleration asked for: torques that give the joints
            # their desired accelerations relative to the root as it actually moves
            M = self._M
            mujoco.mj_fullM(m, d, M)
            out[6:] -= M[6:, :6] @ np.linalg.solve(M[:6, :6], out[:6] - r)
            out[:6] = r
        return out, requested

    def simulated_motion(self) -> Motion:
        """The simulated body as a :class:`~totalcap.sim.core.motion.Motion` on the reference's skeleton (root
        position and local joint rotations of the frames played so far, same fps; end sites and
        joints the humanoid lacks keep the reference's rotations): the ground truth of physics
        mode, e.g. for the dataset's BVH."""
        mo = self.motion
        T = len(self.log.qpos)
        q = np.array(self.log.qpos).reshape(T, -1)
        m = self.h.model
        local = mo.local_quat[:T].copy()
        root = q[:, :3].copy()
        for name in self.h.joint_names:
            j = m.joint("root" if self.h.skeleton.parents[self.h.skeleton.index(name)] < 0 else name)
            a = int(m.jnt_qposadr[j.id]) + (3 if j.type == mujoco.mjtJoint.mjJNT_FREE else 0)
            local[:, mo.skeleton.index(name)] = cv.quat_fix_sign(cv.quat_normalize(q[:, a:a + 4]))
        meta = dict(mo.meta, physics={"reference_shift_m": self.log.reference_shift_m})
        return Motion(mo.skeleton, root, local, mo.fps, name=mo.name, meta=meta)

    def substep_accelerometers(self, sensors) -> tuple[float, np.ndarray]:
        """The accelerometer readings of every physics substep played so far (a playback made
        with ``record_substeps=True``): ``(t0, acc (N, S, 3))``, the clean specific force (m/s²,
        gravity included, sensor frame) of ``sensors`` (S names of :data:`totalcap.sim.core.topology.TC_SENSORS`)
        at the end of each substep; substep ``j`` spans ``t0 + [j, j + 1] · dt`` seconds from
        the first frame (``dt = 1 / (fps · substeps)``; ``t0 < 0``: each frame's window is
        centred on its time). The mean over the ``k = substeps`` substeps of frame ``i``'s
        window, ``acc[i k:(i + 1) k].mean(0)`` (:func:`strapdown`), is that frame's reading."""
        if not self.record_substeps:
            raise ValueError("substep_accelerometers needs a playback made with record_substeps=True")
        for s in sensors:
            if s not in self._acc_sensor:
                raise ValueError(f"unknown sensor {s!r}; the humanoid's accelerometers: {self._acc_sensor}")
        cols = np.array([3 * self._acc_sensor.index(s) + np.arange(3) for s in sensors], int).reshape(-1)
        a = np.array(self._substep_acc, float).reshape(len(self._substep_acc), -1)
        k = self.substeps
        return -(k - k // 2) / (self.fps * k), a[:, cols].reshape(len(a), -1, 3)

    # -- streaming ---------------------------------------------------------------
    def __iter__(self) -> Iterator[tuple[int, mujoco.MjData]]:
        m = self.h.model
        cfg = self.cfg
        d = mujoco.MjData(m)
        out = mujoco.MjData(m)
        ref = mujoco.MjData(m)
        T = len(self.qpos_ref)
        if T == 0:
            return
        d.qpos[:] = self.qpos_ref[0]
        d.qvel[:] = self.qvel_ref[0]
        k = self.substeps
        half = k // 2
        acc = np.zeros(len(self.acc_adr))
        wrench = np.zeros(3)            # sums of |force|, |torque|, |requested force|
        n_sub = 0
        bids = [self.h.body_ids[n] for n in self.h.joint_names]
        root = bids[0]
        cos_lim = np.cos(np.deg2rad(cfg.max_root_angle_deg) / 2.0)
        name = self.motion.name

        n_step, tau, req = 0, None, 0.0     # the controller's output is held between its updates

        def substep(i, s):
            nonlocal n_sub, n_step, tau, req
            mujoco.mj_step1(m, d)
            if n_step % self.control_every == 0:
                q, v, a = self._reference(i, s / k) if i < T - 1 else self._reference(i, 0.0)
                tau, req = self._control(d, q, v, a)
            n_step += 1
            d.qfrc_applied[:] = tau
            mujoco.mj_step2(m, d)
            acc[:] += d.sensordata[self.acc_adr]
            if self.record_substeps:
                self._substep_acc.append(d.sensordata[self.acc_adr].copy())
            wrench[:] += (np.linalg.norm(tau[:3]), np.linalg.norm(tau[3:6]), req)
            n_sub += 1

        for _ in range(k - half):           # warm-up: the half window before frame 0
            substep(0, 0)
        for i in range(T):
            out.qpos[:] = d.qpos
            out.qvel[:] = d.qvel
            out.qfrc_applied[:] = d.qfrc_applied
            out.time = i / self.fps
            for s in range(half):
                substep(i, s)
            mujoco.mj_forward(m, out)
            out.sensordata[self.acc_adr] = acc / max(n_sub, 1)
            fres, tres, req = wrench / max(n_sub, 1)
            acc[:] = 0.0
            wrench[:] = 0.0
            n_sub = 0
            # bookkeeping against the (re-grounded) reference
            self.log.residual_force_n.append(float(fres))
            self.log.residual_torque_nm.append(float(tres))
            self.log.requested_force_n.append(float(req))
            ref.qpos[:] = self.qpos_ref[i]
            mujoco.mj_kinematics(m, ref)
            self.log.reference_foot_low_m.append(
                [float(np.min(geom_lowest_z(m, ref, self._foot_geom_list[f]))) for f in (0, 1)])
            self.log.joint_error_m.append(float(np.linalg.norm(out.xpos[bids] - ref.xpos[bids], axis=1).mean()))
            dz = float(out.xpos[root, 2] - ref.xpos[root, 2])
            self.log.root_height_error_m.append(dz)
            self.log.penetration_m.append(ground_penetration(self.h, out) / 1000.0)
            self.log.foot_points.append(foot_points(self.h, out))
            touching = {int(g) for g in np.asarray(out.contact.geom[:out.ncon]).ravel()}
            self.log.foot_contact.append([bool(touching & f) for f in self._foot_geoms])
            self.log.qpos.append(out.qpos.copy())
            dist = float(np.linalg.norm(out.xpos[root] - ref.xpos[root]))
            cos_half = abs(float(np.dot(out.xquat[root], ref.xquat[root])))
            if abs(dz) > cfg.fall_height_m or dist > 3 * cfg.fall_height_m or cos_half < cos_lim:
                ang = np.rad2deg(2 * np.arccos(min(cos_half, 1.0)))
                raise PhysicsTrackingError(
                    f"motion {name!r}: the simulated body fell or lost the reference at frame {i} "
                    f"(t = {i / self.fps:.2f} s: root {dz * 100:+.1f} cm from the reference height, "
                    f"{dist * 100:.1f} cm from the reference position, orientation {ang:.0f} deg off); "
                    "the motion is not physically trackable (a flying root, acrobatics, or a reference "
                    "the floor cannot support); use kinematic playback")
            yield i, out
            for s in range(half, k):
                substep(i, s)


SWING_HEIGHT_M = 0.02
"""A reference foot whose lowest point is higher than this (m) is in the air for :func:`reference_landings`."""


def touchdowns(contact: np.ndarray, min_air: int = 6) -> np.ndarray:
    """Frames where a foot lands: ``contact (T,)`` bool (the foot touches the floor) turns on
    after at least ``min_air`` frames off (a heel rocking onto the toe is not a new landing)."""
    c = np.asarray(contact, bool)
    on = np.flatnonzero(~c[:-1] & c[1:]) + 1
    off = np.concatenate([[0], np.cumsum(~c)])          # frames off the floor before each frame
    return np.array([i for i in on if off[i] - off[max(i - min_air, 0)] >= min(min_air, i)], int)


def reference_landings(low: np.ndarray, min_air: int = 6, on: float = CONTACT_HEIGHT_M,
                       swing: float = SWING_HEIGHT_M) -> np.ndarray:
    """Frames where a reference foot lands, one per step: its lowest point ``low (T,)`` (m above
    the floor) comes within ``on`` of the floor after a swing, at least ``min_air`` frames higher
    than ``swing`` since it was last within ``on``. A foot that hovers a few millimetres or
    rocks in stance does not land again (the simulated foot's contact flag may flicker there)."""
    out, air, down = [], 0, True
    for i, z in enumerate(np.asarray(low, float)):
        if z < on:
            if not down and air >= min_air:
                out.append(i)
            down, air = True, 0
        elif z > swing:
            down = False
            air += 1
    return np.array(out, int)


def landing_windows(landings: np.ndarray, contact: np.ndarray, window: int = 3, lag: int = 10) -> list[tuple[int, int]]:
    """Frame spans ``[start, stop)`` around each reference landing (:func:`reference_landings`)
    in which to look for its heel-strike peak: from ``window`` frames before it to ``window``
    frames after the simulated foot's first contact (``contact (T,)`` bool) within ``lag``
    frames of it (the simulated foot trails the reference by the tracking delay); landings
    whose span leaves the clip are dropped."""
    c = np.asarray(contact, bool)
    T = len(c)
    out = []
    for i in np.asarray(landings, int):
        j = next((j for j in range(max(i - window, 0), min(i + lag, T)) if c[j]), i)
        a, b = i - window, max(i, j) + window + 1
        if a >= 0 and b <= T:
            out.append((int(a), int(b)))
    return out


def heel_strike_ratio(kinematic: np.ndarray, physics: np.ndarray, windows: list[tuple[int, int]]) -> float:
    """Mean over the landings of the peak of ``physics (T,)`` within each of ``windows``
    (:func:`landing_windows`), over the same mean for ``kinematic (T,)`` (e.g. accelerometer
    magnitudes, m/s², of the two playbacks of one motion); nan without a landing."""
    if not windows:
        return float("nan")
    k = np.mean([np.max(kinematic[a:b]) for a, b in windows])
    p = np.mean([np.max(physics[a:b]) for a, b in windows])
    return float(p / k)


def heel_strike_ratios(kinematic: np.ndarray, physics: np.ndarray, log: "PhysicsLog", feet,
                       windows: list | None = None) -> np.ndarray:
    """:func:`heel_strike_ratio` per column of ``kinematic, physics (T, S)`` (e.g. the
    accelerometer magnitudes of S sensors), over the landings of foot ``feet[s]`` (0 left,
    1 right) in ``log`` (:meth:`PhysicsLog.landing_windows`, or ``windows``: per foot, spans of
    these samples): ``(S,)``."""
    wins = log.landing_windows() if windows is None else windows
    return np.array([heel_strike_ratio(kinematic[:, s], physics[:, s], wins[f]) for s, f in enumerate(feet)])


def accelerometer_traces(motion: Motion, sensors, shape=None, cfg: PhysicsConfig | None = None
                         ) -> tuple[np.ndarray, np.ndarray, "PhysicsPlayback"]:
    """Play ``motion`` kinematically (:func:`totalcap.sim.studio.playback.iter_playback`) and through physics,
    each on its own default humanoid of ``shape`` (:class:`~totalcap.sim.studio.humanoid.BodyShape`, default
    the default shape): ``(kinematic (T, S), physics (T, S), playback)`` — the clean
    accelerometer magnitudes (m/s², specific force) of ``sensors`` (S names of
    :data:`totalcap.sim.core.topology.TC_SENSORS`) per frame, and the finished :class:`PhysicsPlayback` (its
    ``log`` has the contacts and the summary; ``cfg`` its :class:`PhysicsConfig`). A motion
    that cannot be tracked raises :class:`PhysicsTrackingError`."""
    _, kin, phys, pb = accelerometer_traces_at(motion, sensors, (), shape, cfg)
    return kin, phys, pb


@dataclass
class RateTrace:
    """Accelerometer magnitudes of both playbacks of a motion at one output rate
    (:func:`accelerometer_traces_at`).

    Attributes:
        rate_hz: the output rate.
        t: ``(N,)`` the centre of each output interval, s from the motion's first frame.
        kinematic, physics: ``(N, S)`` |specific force| (m/s²), the velocity change over the
            interval divided by its length (what a strap-down integrator outputs at that rate).
    """

    rate_hz: float
    t: np.ndarray
    kinematic: np.ndarray
    physics: np.ndarray

    def windows(self, frame_windows: list[tuple[int, int]], fps: float) -> list[tuple[int, int]]:
        """Frame spans ``[a, b)`` (e.g. :meth:`PhysicsLog.landing_windows`) as spans of this
        trace's samples: those whose centre lies in ``[(a − ½) / fps, (b − ½) / fps)``, the time
        the frames' own readings cover (at ``rate_hz = fps`` the same frames)."""
        tol = 1e-9 / fps
        out = []
        for a, b in frame_windows:
            i, j = np.searchsorted(self.t, [(a - 0.5) / fps - tol, (b - 0.5) / fps - tol])
            if j > i:
                out.append((int(i), int(j)))
        return out

    def heel_strike_ratios(self, log: "PhysicsLog", feet, fps: float) -> np.ndarray:
        """:func:`heel_strike_ratios` at this rate: ``(S,)``, column ``s`` over the landings of
        foot ``feet[s]`` (0 left, 1 right)."""
        return heel_strike_ratios(self.kinematic, self.physics, log, feet,
                                  [self.windows(w, fps) for w in log.landing_windows()])


def strapdown(acc: np.ndarray, n: int) -> np.ndarray:
    """Means of ``acc (N, ...)`` over consecutive blocks of ``n`` samples: ``(N // n, ...)`` (a
    strap-down integrator's output, Δv / Δt, from accelerometer samples at ``n`` × its rate;
    a trailing partial block is dropped)."""
    N = (len(acc) // n) * n
    return np.asarray(acc)[:N].reshape(N // n, n, *np.shape(acc)[1:]).mean(axis=1)


def kinematic_strapdown(site_pos: np.ndarray, fps: float, t0: np.ndarray, t1: np.ndarray,
                        gravity: float = cv.GRAVITY) -> np.ndarray:
    """|specific force| ``(N, S)`` that an accelerometer at world positions ``site_pos (T, S, 3)``
    (m, one row per frame at ``fps``) outputs over the intervals ``[t0, t1]`` (s from the first
    frame, within the clip): the velocity change of the C² cubic spline through the frames over
    the interval divided by its length, less gravity (specific force: a body at rest reads
    ``gravity``). The frames fix the motion only at 1 / fps; the spline is its smoothest
    continuation between them (kinematic playback at a rate above the frame rate)."""
    from scipy.interpolate import CubicSpline

    t = np.arange(len(site_pos)) / fps
    v = CubicSpline(t, np.asarray(site_pos, float), axis=0).derivative()
    t0, t1 = np.asarray(t0, float), np.asarray(t1, float)
    a = (v(t1) - v(t0)) / (t1 - t0)[:, None, None]
    a[..., 2] += gravity
    return np.linalg.norm(a, axis=-1)


def accelerometer_traces_at(motion: Motion, sensors, rates, shape=None, cfg: PhysicsConfig | None = None
                            ) -> tuple[dict, np.ndarray, np.ndarray, "PhysicsPlayback"]:
    """:func:`accelerometer_traces` and the same at other output ``rates`` (Hz): ``(traces,
    kinematic (T, S), physics (T, S), playback)``, ``traces[rate]`` a :class:`RateTrace`.

    Physics at a rate is the strap-down output of its substeps' accelerometer readings
    (:func:`strapdown`; the substep rate, 2880 Hz at 60 fps, is the highest: the accelerometer
    as the simulation samples it); kinematic playback at a rate is :func:`kinematic_strapdown`
    of the sensor sites' positions per frame. A rate must divide the substep rate (``fps ·
    substeps``); an interval is kept where both are defined (within the clip), so at ``rate =
    fps`` the physics samples are the frames' own readings, the first and last frame left out.
    """
    from totalcap.sim.studio.humanoid import compile_humanoid
    from totalcap.sim.studio.playback import iter_playback

    rates = tuple(float(r) for r in rates)
    hp = compile_humanoid(shape)
    pb = PhysicsPlayback(hp, motion, cfg, record_substeps=bool(rates))
    fps, k = pb.fps, pb.substeps
    blocks = {}                                          # rate -> substeps per output interval
    for r in rates:
        n = fps * k / r if r > 0 else 0.5
        if abs(n - round(n)) > 1e-6 or round(n) < 1:
            ok = [fps * k / m for m in range(1, k + 1) if k % m == 0]
            raise ValueError(f"output rate {r:g} Hz: the physics substeps come at {fps * k:g} Hz and a "
                             f"rate must divide it (e.g. {', '.join(f'{x:g}' for x in ok)})")
        blocks[r] = int(round(n))
    h = compile_humanoid(shape)
    sid = [h.model.site(f"imu_{s}").id for s in sensors]
    kin, pos = [], []
    for _, d in iter_playback(h, motion):
        kin.append([np.linalg.norm(h.sensor(d, s, "acc")) for s in sensors])
        if rates:
            pos.append(d.site_xpos[sid].copy())
    phys = np.array([[np.linalg.norm(hp.sensor(d, s, "acc")) for s in sensors] for _, d in pb])
    kin = np.array(kin).reshape(-1, len(sensors))
    phys = phys.reshape(-1, len(sensors))
    traces = {}
    if rates:
        sub_t0, sub = pb.substep_accelerometers(sensors)
        dt = 1.0 / (fps * k)
        T = len(pos)
        for r, n in blocks.items():
            t0 = sub_t0 + np.arange(len(sub) // n) * n * dt
            t1 = t0 + n * dt
            keep = (t0 >= -1e-9 / fps) & (t1 <= (T - 1) / fps + 1e-9 / fps)
            p = np.linalg.norm(strapdown(sub, n), axis=-1)[keep]
            kk = kinematic_strapdown(np.array(pos), fps, t0[keep], t1[keep], float(-hp.model.opt.gravity[2])) \
                if keep.any() else np.zeros((0, len(sensors)))
            traces[r] = RateTrace(r, (t0[keep] + t1[keep]) / 2, kk, p)
    return traces, kin, phys, pb


def physics_report(humanoid: Humanoid, motion: Motion, cfg: PhysicsConfig | None = None) -> dict:
    """Run the physics playback through and summarise it (keys of :meth:`PhysicsLog.summary`).

    A motion that cannot be tracked returns the summary up to the failure with
    ``error`` (the message) and ``fell = True``.
    """
    pb = PhysicsPlayback(humanoid, motion, cfg)
    try:
        for _ in pb:
            pass
    except PhysicsTrackingError as e:
        out = pb.log.summary(motion.fps, pb.cfg.fall_height_m)
        out.update(error=str(e), fell=True)
        return out
    return pb.log.summary(motion.fps, pb.cfg.fall_height_m)
