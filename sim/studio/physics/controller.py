"""The physics playback's controller: a contact-consistent computed-torque controller with a
capped residual root wrench (steps 2–5 of :mod:`totalcap.sim.studio.physics`). Generalised forces
in MuJoCo's ``qfrc`` layout (the free root's 6 degrees of freedom first), N and N m."""
from __future__ import annotations

import mujoco
import numpy as np
from scipy.optimize import nnls

from totalcap.sim.studio.humanoid import Humanoid
from totalcap.sim.studio.physics.config import PhysicsConfig


class ContactController:
    """The generalised force that makes the humanoid follow a reference on the floor:
    ``controller(d, q_ref, v_ref, a_ref)`` → ``(qfrc (nv,), requested residual force N)``
    (:meth:`__call__`). Holds the gains (``Kp = ω²``, ``Kd = 2ζω`` from ``cfg``), the body
    ``weight`` (N) the residual caps scale with, and its work arrays; ``humanoid.model`` is the
    one the playback simulates."""

    def __init__(self, humanoid: Humanoid, cfg: PhysicsConfig):
        m = self.model = humanoid.model
        self.cfg = cfg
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
        self._mesh_geoms_of: dict[int, list[int]] = {}
        self._mesh_vert: dict[int, np.ndarray] = {}
        for g in humanoid.body_geom_ids:
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
                mid = m.geom_dataid[g]
                a = m.mesh_vertadr[mid]
                self._mesh_vert[g] = np.array(m.mesh_vert[a:a + m.mesh_vertnum[mid]], float)
                self._mesh_geoms_of.setdefault(int(m.geom_bodyid[g]), []).append(int(g))

    def __call__(self, d: mujoco.MjData, q_ref, v_ref, a_ref) -> tuple[np.ndarray, float]:
        """Generalised force to apply (root residual in [:6]) and the requested residual force, N."""
        m = self.model
        dq = np.zeros(m.nv)
        mujoco.mj_differentiatePos(m, dq, 1.0, d.qpos, q_ref)
        qacc = a_ref + self.kp * dq + self.kd * (v_ref - d.qvel)
        self._ref.qpos[:] = q_ref
        mujoco.mj_kinematics(m, self._ref)
        mujoco.mj_comPos(m, self._ref)
        Jn, Jt1, Jt2, P, B = self._contact_jacobians(d)
        held = self._held(d, P, B, v_ref)
        Jn, Jt1, Jt2, B = Jn[held], Jt1[held], Jt2[held], B[held]
        if len(Jn):
            qacc = self._consistent(d, qacc, Jn, Jt1, Jt2, B)
        b = np.zeros(m.nv)
        mujoco.mj_mulM(m, d, b, qacc)
        b += d.qfrc_bias - d.qfrc_passive
        out = b.copy()
        if len(Jn):
            out -= self._planned_contact_force(d, b, Jn, Jt1, Jt2, B, v_ref)
        requested = float(np.linalg.norm(out[:3]))
        return self._cap_residual(d, out, requested), requested

    def _consistent(self, d: mujoco.MjData, qacc: np.ndarray, Jn, Jt1, Jt2, B) -> np.ndarray:
        """``qacc`` changed least (in the root-weighted metric) so that the held contacts (rows
        ``Jn, Jt1, Jt2`` on bodies ``B``) do not accelerate into or along the floor, their velocity
        damped; a body held at one point keeps its desired angular acceleration (the least-energy
        correction would otherwise spin the light foot about that point)."""
        m, cfg = self.model, self.cfg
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
        return qacc - MiJ.T @ np.linalg.solve(G, J @ qacc - rhs)

    def _planned_contact_force(self, d: mujoco.MjData, b: np.ndarray, Jn, Jt1, Jt2, B, v_ref) -> np.ndarray:
        """``(nv,)`` generalised force of the contact forces planned at the held contacts and under
        the soles that touch (friction pyramid, NNLS) to carry the root's part of ``b``."""
        mu = self.cfg.planning_friction
        Sn, St1, St2, P, SB = self._support_jacobians(d, B)
        keep = self._held(d, P, SB, v_ref)
        Sn, St1, St2 = (np.vstack([x, y[keep]]) for x, y in ((Jn, Sn), (Jt1, St1), (Jt2, St2)))
        A = np.vstack([Sn + mu * St1, Sn - mu * St1, Sn + mu * St2, Sn - mu * St2]).T   # (nv, 4n)
        lhs = np.vstack([A[:6], self._eps * np.eye(A.shape[1])])
        rhs = np.concatenate([b[:6], np.zeros(A.shape[1])])
        lam, _ = nnls(lhs, rhs, maxiter=50 * A.shape[1])
        return A @ lam

    def _cap_residual(self, d: mujoco.MjData, out: np.ndarray, requested: float) -> np.ndarray:
        """``out`` with its root residual capped (``residual_force_cap``, ``residual_torque_cap`` ×
        weight); where the cap bites, the joint torques recomputed for the root's actual
        acceleration."""
        cfg = self.cfg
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
            mujoco.mj_fullM(self.model, d, M)
            out[6:] -= M[6:, :6] @ np.linalg.solve(M[:6, :6], out[:6] - r)
            out[:6] = r
        return out

    def _contact_jacobians(self, d: mujoco.MjData):
        """``(Jn, Jt1, Jt2, P, B)``: normal and tangential Jacobians ``(K, nv)`` of the K
        contact points in their contact frames (normal pointing out of the floor), read
        from MuJoCo's own constraint rows (elliptic cone: normal, then two tangents), their
        world positions ``(K, 3)`` m and the body ids ``(K,)`` they are on."""
        m = self.model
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
        ``self._ref``, evaluated by :meth:`__call__`). When none would be held, all those the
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
            mujoco.mj_jacBody(self.model, r, self._jp, self._jr, b)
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
        m = self.model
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
