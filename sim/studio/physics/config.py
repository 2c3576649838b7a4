"""The physics playback's parameters and its failure (:class:`PhysicsConfig`, :class:`PhysicsTrackingError`)."""
from __future__ import annotations

from dataclasses import asdict, dataclass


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


