"""N worlds of one MuJoCo scene on MuJoCo Warp (``mujoco_warp``), with their state as torch tensors.

:class:`WarpSim` holds an ``mjw.Model`` and an ``mjw.Data`` of ``nworld`` worlds on one warp device and
exposes the arrays the controller and the envs read — joint positions and velocities, bias forces,
controls, sensors, mocap positions — as torch tensors **sharing warp's memory** (``wp.to_torch``):
writing a torque tensor into :attr:`WarpSim.ctrl` is a device-side copy, never a host round trip, and
the views stay valid for the simulator's life (MuJoCo Warp never reallocates ``Data``'s arrays).

The stepping protocol is the C backend's (:class:`envs.base.JacoBatchedEnv`): one MuJoCo step is
``step2`` (actuation, constraint solve, integration) followed by ``step1`` (kinematics, collisions,
inertia, bias forces, sensors of the *new* state), so after :meth:`WarpSim.step` everything derived
(``M``, ``qfrc_bias``, ``sensordata``, contacts) belongs to the state that ``qpos`` / ``qvel`` hold,
and the contacts and constraint forces of the substep's solve are in the data between the two halves.
One difference: MuJoCo Warp's ``step1`` clears all of ``sensordata``, so acceleration-stage sensors (contact
sensors, such as the robot-contact sensor of :func:`envs.scene.add_robot_sensors`) read zero after a step or
:meth:`WarpSim.set_state`, where MuJoCo C keeps ``step2``'s values; read them in ``step``'s ``after_solve``.

Precision: MuJoCo Warp computes in float32 (MuJoCo C: float64); ``tests/test_warp_sim.py`` bounds the
difference.  Mass matrix: MuJoCo Warp stores the joint-space inertia as MuJoCo's CSR lower triangle
``M [nworld, nC]`` (``model.M_rowadr`` / ``M_colind``); :meth:`WarpSim.mass_matrix` scatters it into a dense
symmetric ``[nworld, nv, nv]`` buffer with one indexed copy on the device.

On CUDA devices warp's launches go to torch's current stream, so the torch ops before and after a
step are ordered with it without synchronisation.  On warp's CPU device kernels run serially on one
thread: correct, slow, meant for tests.  The first step of a process compiles MuJoCo Warp's kernels
for the scene (cached in warp's kernel cache, ``wp.config.kernel_cache_dir``, by default
``~/.cache/warp/<warp version>``).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import mujoco
import mujoco_warp as mjw
import numpy as np
import torch
import warp as wp

#: Default contact and constraint capacities per world: the arm's capsules against the floor, a table and
#: a few spheres give a handful of contacts; each contact of condim 3 with a pyramidal cone takes 4
#: constraint rows and each limited joint near its limit one more.
DEFAULT_NCONMAX = 16
DEFAULT_NJMAX = 96


@dataclass
class Contacts:
    """The contacts of all worlds, as torch tensors over MuJoCo Warp's pool of ``C = N · nconmax`` contact slots (no host
    synchronisation: slots past the detected count are masked out by :attr:`valid`, their other entries are stale).

    Attributes:
        valid: ``[C]`` bool, the slot holds a contact detected by the last collision pass.
        world: ``[C]`` int32, its world.
        geom: ``[C, 2]`` int32, its geom ids (MuJoCo's ``geom1``, ``geom2``).
        dist: ``[C]`` distance between the geoms (m; negative: penetration).
        force: ``[C, 6]`` force and torque in the contact frame (normal first, N and N·m) from the last constraint solve.
        included: ``[C]`` bool, the contact has constraint rows (MuJoCo C's ``exclude == 0``: within its margin, and
            not excluded by the model).
    """

    valid: torch.Tensor
    world: torch.Tensor
    geom: torch.Tensor
    dist: torch.Tensor
    force: torch.Tensor
    included: torch.Tensor


def dense_inertia_index(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """``(src, dst)`` int64 index pairs: entry ``src[k]`` of MuJoCo's CSR inertia ``M`` (``[nC]``) is entry ``dst[k]``
    of the row-major dense ``[nv, nv]`` matrix; both triangles are listed (the off-diagonal entries twice),
    unstored entries (dofs of different kinematic trees) stay zero."""
    src, dst = [], []
    nv = model.nv
    for r in range(nv):
        start = int(model.M_rowadr[r])
        for k in range(start, start + int(model.M_rownnz[r])):
            c = int(model.M_colind[k])
            src.append(k)
            dst.append(r * nv + c)
            if c != r:
                src.append(k)
                dst.append(c * nv + r)
    return np.asarray(src, dtype=np.int64), np.asarray(dst, dtype=np.int64)


class WarpSim:
    """``nworld`` simulations of ``model`` on MuJoCo Warp; see the module docstring.

    Args:
        model: the compiled scene (host); its options (time step, integrator, solver) are the simulation's.
        nworld: number of worlds ``N``.
        device: a warp or torch device name or a ``torch.device`` (``"cpu"``, ``"cuda:0"``); ``None``: warp's default.
        nconmax: contacts allocated per world (MuJoCo Warp pools them over all worlds: ``N · nconmax``).
        njmax: constraint rows allocated per world (no world may exceed it).
        qpos: ``[nq]`` initial joint positions of every world (default ``model.qpos0``); velocities start at 0.

    Attributes (torch views of warp's arrays, float32 on :attr:`device`, leading dimension ``N``):
        qpos ``[N, nq]`` (rad, m), qvel ``[N, nv]`` (rad/s, m/s), ctrl ``[N, nu]`` (actuator inputs: N·m for the
        arm's motors), qfrc_bias ``[N, nv]`` (Coriolis, centrifugal and gravity forces, N·m), sensordata
        ``[N, nsensordata]`` (acceleration-stage sensors only inside ``after_solve``), mocap_pos ``[N, nmocap, 3]``
        (m, world; an edit takes effect at the next ``step1``: :meth:`set_state` or :meth:`step`), time ``[N]`` (s).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        nworld: int,
        *,
        device: str | torch.device | None = None,
        nconmax: int = DEFAULT_NCONMAX,
        njmax: int = DEFAULT_NJMAX,
        qpos: np.ndarray | None = None,
    ) -> None:
        if nworld < 1:
            raise ValueError(f"nworld must be >= 1, got {nworld}")
        self.model, self.nworld = model, nworld
        self.wp_device = wp.get_device(None if device is None else str(device))
        self.device = torch.device(wp.device_to_torch(self.wp_device))
        host = mujoco.MjData(model)
        if qpos is not None:
            host.qpos[:] = qpos
        mujoco.mj_forward(model, host)
        with self._scope():
            self.m = mjw.put_model(model)
            self.d = mjw.put_data(model, host, nworld=nworld, nconmax=nconmax, njmax=njmax)
        d = self.d
        self.qpos = wp.to_torch(d.qpos)
        self.qvel = wp.to_torch(d.qvel)
        self.ctrl = wp.to_torch(d.ctrl)
        self.qfrc_bias = wp.to_torch(d.qfrc_bias)
        self.sensordata = wp.to_torch(d.sensordata)
        self.mocap_pos = wp.to_torch(d.mocap_pos)
        self.time = wp.to_torch(d.time)
        self._qacc_warmstart = wp.to_torch(d.qacc_warmstart)
        # what the integrator advances: a world left out of a step gets these back
        self._integrated = [self.qpos, self.qvel, wp.to_torch(d.act), self._qacc_warmstart, self.time]
        self._inertia_csr = wp.to_torch(d.M)
        src, dst = dense_inertia_index(model)
        self._inertia_src = torch.as_tensor(src, device=self.device)
        self._inertia_dst = torch.as_tensor(dst, device=self.device)
        self._dense = torch.zeros(nworld, model.nv * model.nv, dtype=self._inertia_csr.dtype, device=self.device)
        # contact forces are decoded per pool slot (mjw.contact_force) into one preallocated array
        naconmax = d.naconmax
        self._contact_slots = wp.array(np.arange(naconmax, dtype=np.int32), dtype=wp.int32, device=self.wp_device)
        self._contact_force = wp.zeros(naconmax, dtype=wp.spatial_vector, device=self.wp_device)
        self._slot_index = torch.arange(naconmax, device=self.device)
        self._nacon = wp.to_torch(d.nacon)

    @contextlib.contextmanager
    def _scope(self) -> Iterator[None]:
        """Warp's device and, on CUDA, torch's current stream for the launches inside."""
        with wp.ScopedDevice(self.wp_device):
            if self.wp_device.is_cuda:
                with wp.ScopedStream(wp.stream_from_torch(torch.cuda.current_stream(self.device))):
                    yield
            else:
                yield

    def set_state(self, qpos: torch.Tensor, qvel: torch.Tensor, env_ids: torch.Tensor | None = None) -> None:
        """Put worlds ``env_ids`` (``[k]`` int64; ``None``: all) at ``qpos [k, nq]`` / ``qvel [k, nv]`` (any float dtype,
        any device: copied onto the simulator's), clear their solver warm start (as ``mj_resetData`` does, so the same
        state gives the same next step as a fresh MuJoCo C data) and recompute every world's derived quantities
        (``step1``: kinematics, contacts, inertia, bias forces, sensors)."""
        if env_ids is None:
            self.qpos.copy_(qpos)
            self.qvel.copy_(qvel)
            self._qacc_warmstart.zero_()
        else:
            ids = env_ids.to(self.device)
            self.qpos[ids] = qpos.to(self.device, self.qpos.dtype)
            self.qvel[ids] = qvel.to(self.device, self.qvel.dtype)
            self._qacc_warmstart[ids] = 0.0
        with self._scope():
            mjw.step1(self.m, self.d)

    def step(
        self,
        ctrl: torch.Tensor | None = None,
        substeps: int = 1,
        after_solve: Callable[[], None] | None = None,
        active: torch.Tensor | None = None,
    ) -> None:
        """``substeps`` MuJoCo steps of every world at constant control ``ctrl [N, k]`` (the first ``k`` actuators;
        ``None``: keep :attr:`ctrl`).  The control is copied device-side into warp's array; MuJoCo clamps it to
        the actuators' ``ctrlrange`` where they are ``ctrllimited`` (the Jaco's motors are).

        ``after_solve`` runs after each substep's ``step2``, before its ``step1``: the contacts (:meth:`contacts`) and
        the contact sensors are then those the substep's constraint solve gave forces to, as the C env reads them
        (device-side torch work there, e.g. accumulating each world's largest contact force, needs no host sync).

        ``active`` (``[N]`` bool) steps only those worlds: MuJoCo Warp steps every world, so the others' integrated
        state (positions, velocities, activations, warm start, time) is put back afterwards and one more ``step1``
        recomputes their derived quantities; contacts seen in ``after_solve`` include theirs (mask them there)."""
        if ctrl is not None:
            self.ctrl[:, : ctrl.shape[-1]].copy_(ctrl)
        saved = None if active is None else [t.clone() for t in self._integrated]
        with self._scope():
            for _ in range(substeps):
                mjw.step2(self.m, self.d)
                if after_solve is not None:
                    after_solve()
                mjw.step1(self.m, self.d)
            if saved is not None:
                keep = ~active.to(self.device, torch.bool)
                for now, before in zip(self._integrated, saved):
                    now.copy_(torch.where(keep.view(-1, *([1] * (now.dim() - 1))), before, now))
                mjw.step1(self.m, self.d)

    def contacts(self) -> Contacts:
        """The contacts in the data now (:class:`Contacts`), with the forces of the last constraint solve: call it from
        :meth:`step`'s ``after_solve`` for the forces of that substep's contacts.  Tensors other than ``force`` are
        views of warp's arrays."""
        d = self.d
        with self._scope():
            mjw.contact_force(self.m, d, self._contact_slots, False, self._contact_force)
        return Contacts(
            valid=self._slot_index < self._nacon,
            world=wp.to_torch(d.contact.worldid),
            geom=wp.to_torch(d.contact.geom),
            dist=wp.to_torch(d.contact.dist),
            force=wp.to_torch(self._contact_force).clone(),
            included=wp.to_torch(d.contact.efc_address)[:, 0] >= 0,
        )

    @property
    def inertia_csr(self) -> torch.Tensor:
        """``[N, nC]`` MuJoCo's sparse joint-space inertia ``M`` of the current state (a view of warp's array; entry order
        ``model.M_rowadr`` / ``M_colind``, as ``MjData.M``)."""
        return self._inertia_csr

    def mass_matrix(self) -> torch.Tensor:
        """``[N, nv, nv]`` dense joint-space inertia (kg·m², symmetric) of the current state, scattered from the CSR
        ``M`` on the device.  The returned tensor is one buffer, rewritten by every call."""
        self._dense[:, self._inertia_dst] = self._inertia_csr[:, self._inertia_src]
        return self._dense.view(self.nworld, self.model.nv, self.model.nv)
