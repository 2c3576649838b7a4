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
(``scripts/landing_kinematics.py`` measures a reference's landings). The physics steps at
1/2880 s (48 substeps a frame) under a 960 Hz controller: with fewer substeps MuJoCo's 2 ms
contact sits at its limit of two timesteps and the mocap walks' heel-strike figures depend on
the timestep (docs/physics.md has the figures per substep count).
``accelerometer_traces_at`` (``benchmarks/heel_strike.py``, the heel-strike diagnostics) reads both playbacks at output rates up to the substeps' (the
strap-down output of the substeps' readings, ``PhysicsPlayback(record_substeps=True)``), where
the floor's stop, a few ms long, reads well above the reference's, which its frames spread over
1/60 s; those sub-frame readings also carry the contact solver's single-substep impulses and
depend on the timestep and the contact's stiffness, so they are for diagnosis, not a sensor
model. Landings are the
reference's (:func:`~totalcap.sim.studio.physics.landings.reference_landings`, one per step), not the simulated foot's contact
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

The package: :mod:`.config` (:class:`PhysicsConfig`, :class:`PhysicsTrackingError`),
:mod:`.reference` (the reference's preparation), :mod:`.controller` (:class:`ContactController`),
:mod:`.landings` (the feet's landings and touchdowns) and :mod:`.playback`
(:class:`PhysicsPlayback`, :class:`PhysicsLog`, :func:`physics_report`).

Conventions: metres, seconds, Z up, quaternions w x y z (:mod:`totalcap.sim.core.conventions`).
"""
from __future__ import annotations

from totalcap.sim.studio.physics.config import PhysicsConfig, PhysicsTrackingError
from totalcap.sim.studio.physics.controller import ContactController
from totalcap.sim.studio.physics.landings import (
    CONTACT_HEIGHT_M,
    SWING_HEIGHT_M,
    landing_windows,
    reference_landings,
    touchdowns,
)
from totalcap.sim.studio.physics.playback import PhysicsLog, PhysicsPlayback, physics_report
from totalcap.sim.studio.physics.reference import (
    clear_gliding_heels,
    plant_stance_feet,
    prepare_reference,
    reference_floor_shift,
)

__all__ = [
    "CONTACT_HEIGHT_M", "SWING_HEIGHT_M", "ContactController", "PhysicsConfig", "PhysicsLog",
    "PhysicsPlayback", "PhysicsTrackingError", "clear_gliding_heels", "landing_windows",
    "physics_report", "plant_stance_feet", "prepare_reference", "reference_floor_shift",
    "reference_landings", "touchdowns",
]
