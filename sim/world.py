"""The pybullet farm: ground, fence, plants, stones, walking people and a TurtleBot3 Burger.

Field frame: x east, y north, metres, origin at the south-west fence corner. The robot pose is
that of ``base_link`` projected on the ground (x, y [m], yaw [rad]); ``base_scan`` sits
0.032 m behind it at 0.182 m above the ground.

Physics decides motion and contacts: the wheels are velocity-controlled joints with a torque
limit and Coulomb friction, so the robot has inertia, bounded acceleration and can slip.
The LiDAR is an analytic 2-D ray caster (``sim.lidar``) over the same geometry; plants, stones and
people are vertical cylinders, so the scan plane cuts them as circles. Each world owns its own
pybullet DIRECT client (never the global one); call :meth:`FarmWorld.close`.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim.lidar import LDS01, Lidar, LidarConfig, cast_rays
from sim.people import Walkers
from sim.randomization import DomainRandomization, Randomized
from ugv_stack.errors import UserError
from ugv_stack.field import PERSON_HEIGHT_M, FieldMap
from ugv_stack.messages import Header, Imu, Odometry, Pose2D, Scan


def _import_pybullet():
    """pybullet, imported with file descriptor 2 muted: its C code prints its build time on
    stderr at import, which would stand before every command's one-line error."""
    import sys

    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            import pybullet
    finally:
        os.dup2(saved, 2)
        os.close(saved)
    return pybullet


pb = _import_pybullet()

URDF_PATH = Path(__file__).resolve().parent / "assets" / "turtlebot3_burger.urdf"

PHYSICS_DT = 0.05  # physics step [s]: 2 per 0.1 s control step
PHYSICS_DT_UNEVEN = 0.025  # on the uneven-ground heightfield [s]
SOLVER_ITERATIONS = 20  # with the geared wheel inertia: speed error < 0.1 %, no creep
WHEEL_RADIUS = 0.033  # [m]
WHEEL_SEPARATION = 0.160  # [m]
V_LIMIT = 0.22  # [m/s]
W_LIMIT = 2.84  # [rad/s]
WHEEL_ACCEL = 1.0  # slew limit of each wheel's surface speed [m/s^2] (Gazebo DiffDrive)
WHEEL_TORQUE = 0.5  # motor torque limit [N m] (XL430 stall torque is about 1.4 N m)
BASE_Z = 0.010  # base_link above the ground [m]
COM_OFFSET = (-0.032, 0.0, 0.070)  # base_link inertial origin in base_link [m]
SCAN_OFFSET = (-0.032, 0.172)  # base_scan in base_link: x, z [m]
ROBOT_RADIUS = 0.125  # bounding circle of the footprint about base_link [m]
FENCE_HEIGHT = 0.5  # [m]
FENCE_THICKNESS = 0.1  # [m], outside the field rectangle
PROXY_RADIUS = 0.40  # plants with a surface this close to the robot exist in the engine [m]
PARK_XY = -1000.0  # where unused plant proxies wait [m]
STONE_HEIGHT = 0.25  # stones are boulders taller than the scan plane [m]
CONTACT_MARGIN = 0.05  # contacts are queried only when a surface is this close [m]
START_CLEAR_S = 3.0  # no person comes within START_CLEAR_M of the start for this long [s]
START_CLEAR_M = 0.6  # [m], robot centre to body surface
START_REDRAWS = 20  # at most this many redraws of people's positions at reset
# Encounter episodes (training curriculum): a person walks into the parked robot after the clear
# start and within ENCOUNTER_S, unless it moves out of the way.
ENCOUNTER_S = 10.0  # [s]
ENCOUNTER_M = 0.1  # robot centre to the body surface below this is a contact when parked [m]
ENCOUNTER_REDRAWS = 40  # draws of people's positions tried for one
ENCOUNTER_DT = 0.1  # time step of the encounter checks and of a route's points [s]
ROUTE_ENCOUNTER_M = 0.3  # the same for a route: its timing is nominal, so a wider miss [m]
LEFT, RIGHT, CASTER, GUARDS, SCAN_LINK = 0, 1, 2, (3, 4), 5  # URDF joint / link indices
# Collision filter bits; pybullet collides a pair when (groupA & maskB) OR (groupB & maskA).
GROUND, OBSTACLE, BODY, WHEEL, GUARD = 1, 2, 4, 8, 16


@dataclass(frozen=True)
class ContactEvent:
    """A physical contact of the robot with ``kind`` ("plant", "stone", "fence", "person").

    ``index`` is the plant index in ``FieldMap.plants``, the stone, person or fence side
    (0 south, 1 east, 2 north, 3 west); ``t`` [s] sim time; ``x``, ``y`` [m] contact point.
    """

    kind: str
    index: int
    t: float
    x: float
    y: float


def _yaw(q) -> float:
    x, y, z, w = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class FarmWorld:
    """A field in pybullet with a TurtleBot3 Burger; see the module docstring for frames."""

    def __init__(
        self,
        field: FieldMap,
        *,
        seed: int,
        mode: str = "static",
        lidar: LidarConfig = LDS01,
        physics_dt: float | None = None,
        odom_noise: float = 0.01,
        imu_noise: float = 0.005,
        randomize: DomainRandomization | None = None,
        uneven_ground: bool = False,
        gui: bool = False,
    ) -> None:
        """``odom_noise``: relative std of each wheel-speed reading [-]; ``imu_noise``: yaw-rate
        std [rad/s]; ``mode`` "dynamic" adds the field's walking people; ``physics_dt`` [s]
        defaults to 0.05 (0.025 on uneven ground) and must divide the control period."""
        if mode not in ("static", "dynamic"):
            raise ValueError(f"mode must be 'static' or 'dynamic', got {mode!r}")
        self.field = field
        self.mode = mode
        self.lidar = Lidar(lidar)
        if physics_dt is None:  # heightfield contacts need the finer step
            physics_dt = PHYSICS_DT_UNEVEN if uneven_ground else PHYSICS_DT
        self.physics_dt = float(physics_dt)
        self.odom_noise = float(odom_noise)
        self.imu_noise = float(imu_noise)
        self.randomize = randomize
        self.uneven_ground = uneven_ground
        self.gui = gui
        self._seed = int(seed)
        self.rng = np.random.default_rng(seed)
        if gui and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise UserError("--gui: the pybullet window needs a display (DISPLAY is not set)")
        self._cid = pb.connect(pb.GUI if gui else pb.DIRECT)
        if self._cid < 0:
            raise RuntimeError("pybullet: could not connect a physics client")
        self._kinds: dict[int, tuple[str, int]] = {}
        self.time = 0.0
        self.episode = 0
        self.dr = Randomized()
        self._build()
        self.reset(Pose2D(field.width / 2, field.height / 2, 0.0), seed=seed)

    # -- construction ---------------------------------------------------------------------
    def _build(self) -> None:
        """A fresh engine: ground, robot, then the field's bodies (about 7 ms)."""
        c = self._cid
        pb.resetSimulation(physicsClientId=c)
        pb.setGravity(0, 0, -9.81, physicsClientId=c)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=self.physics_dt,
            numSolverIterations=SOLVER_ITERATIONS,
            numSubSteps=0,
            deterministicOverlappingPairs=1,
            physicsClientId=c,
        )
        if self.uneven_ground:
            self.ground = self._heightfield()
        else:
            plane = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=c)
            self.ground = pb.createMultiBody(0, plane, physicsClientId=c)
        pb.changeDynamics(self.ground, -1, lateralFriction=1.0, physicsClientId=c)
        pb.setCollisionFilterGroupMask(self.ground, -1, GROUND, WHEEL | BODY, physicsClientId=c)
        self.robot = pb.loadURDF(
            str(URDF_PATH),
            [0, 0, BASE_Z],
            flags=pb.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=c,
        )
        # Wheel spheres roll on the ground only; the wheel-cylinder guards meet obstacles only.
        links = [(-1, BODY), (CASTER, BODY), (SCAN_LINK, BODY), (LEFT, WHEEL), (RIGHT, WHEEL)]
        links += [(g, GUARD) for g in GUARDS]
        masks = {BODY: GROUND | OBSTACLE, WHEEL: GROUND, GUARD: OBSTACLE}
        for link, group in links:
            pb.setCollisionFilterGroupMask(self.robot, link, group, masks[group], physicsClientId=c)
        self._base_mass = pb.getDynamicsInfo(self.robot, -1, physicsClientId=c)[0]
        self._scan_mass = pb.getDynamicsInfo(self.robot, SCAN_LINK, physicsClientId=c)[0]
        pb.changeDynamics(
            self.robot,
            CASTER,
            lateralFriction=0.0,
            rollingFriction=0.0,
            spinningFriction=0.0,
            physicsClientId=c,
        )
        self._field_bodies: list[int] = []
        self._build_field()
        self._dirty = False

    def _build_field(self) -> None:
        """Fence walls, stones and people as bodies; plants through a pool of proxy bodies.

        Every static body costs time in each physics step (Bullet refreshes all bounding
        boxes), so only the plants near the robot exist in the engine: before each control step
        a pooled cylinder is moved onto every plant whose surface is within ``PROXY_RADIUS`` of
        the robot, and pooled cylinders far from it are parked. Contacts are with those bodies.
        """
        c, fm = self._cid, self.field
        for body in self._field_bodies:
            pb.removeBody(body, physicsClientId=c)
        self._field_bodies, self._kinds = [], {}
        w, h, t = fm.width, fm.height, FENCE_THICKNESS
        walls = [  # (centre x, centre y, half x, half y): south, east, north, west
            (w / 2, -t / 2, w / 2 + t, t / 2),
            (w + t / 2, h / 2, t / 2, h / 2 + t),
            (w / 2, h + t / 2, w / 2 + t, t / 2),
            (-t / 2, h / 2, t / 2, h / 2 + t),
        ]
        for side, (cx, cy, hx, hy) in enumerate(walls):
            shape = pb.createCollisionShape(
                pb.GEOM_BOX, halfExtents=[hx, hy, FENCE_HEIGHT / 2], physicsClientId=c
            )
            body = pb.createMultiBody(
                0, shape, basePosition=[cx, cy, FENCE_HEIGHT / 2], physicsClientId=c
            )
            self._register(body, "fence", side)
        for j, s in enumerate(fm.stones):
            self._register(self._cylinder(s.radius, STONE_HEIGHT, *s.center), "stone", j)
        self.people_ids: list[int] = []
        if self.mode == "dynamic":
            for k, person in enumerate(fm.people):
                q = person.waypoints[0]
                body = self._cylinder(person.radius, PERSON_HEIGHT_M, q[0], q[1])
                self._register(body, "person", k)
                self.people_ids.append(body)
        # Plant proxies, one pool per plant shape (radius, height).
        shapes = np.round(np.column_stack([fm.plant_radii, fm.plant_heights]), 6)
        keys, self._plant_shape = (
            np.unique(shapes, axis=0, return_inverse=True)
            if len(shapes)
            else (np.zeros((0, 2)), [])
        )
        self._plant_shape = np.asarray(self._plant_shape, dtype=np.int64).ravel()
        self._shape_dims = [(float(r), float(hh)) for r, hh in keys]
        self._pool_free: list[list[int]] = [[] for _ in self._shape_dims]
        self._proxy_body: dict[int, int] = {}  # plant index -> body
        self._proxy_plant: dict[int, int] = {}  # body -> plant index
        if self.gui:
            for (x, y), r, hh in zip(fm.plants, fm.plant_radii, fm.plant_heights, strict=True):
                vis = pb.createVisualShape(
                    pb.GEOM_CYLINDER,
                    radius=r,
                    length=hh,
                    rgbaColor=[0.2, 0.6, 0.2, 1],
                    physicsClientId=c,
                )
                self._field_bodies.append(
                    pb.createMultiBody(0, -1, vis, basePosition=[x, y, hh / 2], physicsClientId=c)
                )
        self._scan_geometry()

    def _cylinder(self, radius: float, height: float, x: float, y: float) -> int:
        c = self._cid
        shape = pb.createCollisionShape(
            pb.GEOM_CYLINDER, radius=radius, height=height, physicsClientId=c
        )
        vis = -1
        if self.gui:
            vis = pb.createVisualShape(
                pb.GEOM_CYLINDER, radius=radius, length=height, physicsClientId=c
            )
        return pb.createMultiBody(0, shape, vis, basePosition=[x, y, height / 2], physicsClientId=c)

    def _register(self, body: int, kind: str, index: int) -> None:
        self._kinds[body] = (kind, index)
        self._field_bodies.append(body)
        pb.setCollisionFilterGroupMask(body, -1, OBSTACLE, BODY | GUARD, physicsClientId=self._cid)

    def _park_proxies(self) -> None:
        """Return every plant proxy to its pool in a canonical order (history-free resets)."""
        for i in list(self._proxy_body):
            body = self._proxy_body.pop(i)
            del self._proxy_plant[body]
            self._pool_free[self._plant_shape[i]].append(body)
        for k, free in enumerate(self._pool_free):
            free.sort(reverse=True)
            for body in free:
                pb.resetBasePositionAndOrientation(
                    body, [PARK_XY, PARK_XY + body, -5.0], [0, 0, 0, 1], physicsClientId=self._cid
                )
            self._pool_free[k] = free

    def _update_proxies(self, x: float, y: float) -> None:
        """Put a proxy body on every plant whose surface is within PROXY_RADIUS of (x, y)."""
        fm, c = self.field, self._cid
        if not len(fm.plants):
            return
        d = np.hypot(fm.plants[:, 0] - x, fm.plants[:, 1] - y) - fm.plant_radii
        need = set(np.flatnonzero(d < PROXY_RADIUS).tolist())
        for i in [i for i in self._proxy_body if i not in need]:
            body = self._proxy_body.pop(i)
            del self._proxy_plant[body]
            pb.resetBasePositionAndOrientation(
                body, [PARK_XY, PARK_XY + body, -5.0], [0, 0, 0, 1], physicsClientId=c
            )
            self._pool_free[self._plant_shape[i]].append(body)
        for i in sorted(need - self._proxy_body.keys()):
            k = int(self._plant_shape[i])
            r, hh = self._shape_dims[k]
            px, py = fm.plants[i]
            if self._pool_free[k]:
                body = self._pool_free[k].pop()
                pb.resetBasePositionAndOrientation(
                    body, [px, py, hh / 2], [0, 0, 0, 1], physicsClientId=c
                )
            else:
                shape = pb.createCollisionShape(
                    pb.GEOM_CYLINDER, radius=r, height=hh, physicsClientId=c
                )
                body = pb.createMultiBody(
                    0, shape, basePosition=[px, py, hh / 2], physicsClientId=c
                )
                self._register(body, "plant", -1)
            self._proxy_body[i] = body
            self._proxy_plant[body] = i

    def _scan_geometry(self) -> None:
        """Circles the scan plane cuts (plants and stones taller than it), for the LiDAR."""
        fm = self.field
        radii, heights = fm.plant_radii, fm.plant_heights
        scan_z = BASE_Z + SCAN_OFFSET[1]
        tall = heights > scan_z
        self._static_c = np.vstack([fm.plants[tall], fm.stone_centers])
        self._static_r = np.concatenate([radii[tall], fm.stone_radii])
        self._all_c, self._all_r = fm.static_circles()

    def set_field(self, field: FieldMap) -> None:
        """Rebuild the world for another field (same client); call :meth:`reset` next."""
        self.field = field
        self._build()
        self.reset(Pose2D(field.width / 2, field.height / 2, 0.0))

    def _heightfield(self) -> int:
        """Gently uneven ground: bumps of up to about +/- 1 cm on a 0.25 m grid, seeded."""
        fm, cell = self.field, 0.25
        nx = int(math.ceil((fm.width + 2.0) / cell)) + 1
        ny = int(math.ceil((fm.height + 2.0) / cell)) + 1
        rng = np.random.default_rng([self._seed, 7])
        z = rng.uniform(-0.01, 0.01, (ny, nx))
        z = (z + np.roll(z, 1, 0) + np.roll(z, 1, 1)) / 3.0  # smooth a little
        z -= (z.max() + z.min()) / 2  # pybullet centres the field on mid-height
        shape = pb.createCollisionShape(
            pb.GEOM_HEIGHTFIELD,
            meshScale=[cell, cell, 1.0],
            heightfieldData=z.ravel().tolist(),
            numHeightfieldRows=nx,
            numHeightfieldColumns=ny,
            physicsClientId=self._cid,
        )
        body = pb.createMultiBody(
            0,
            shape,
            basePosition=[(nx - 1) * cell / 2 - 1.0, (ny - 1) * cell / 2 - 1.0, 0.0],
            physicsClientId=self._cid,
        )
        self._hf = (z, cell)
        return body

    # -- episode --------------------------------------------------------------------------
    def reset(
        self,
        pose: Pose2D,
        *,
        seed: int | None = None,
        encounter: bool = False,
        route: np.ndarray | None = None,
    ) -> None:
        """Place the robot at rest at ``pose``, restart time; ``seed`` reseeds the noise.

        The engine is rebuilt (about 7 ms) after any stepping, so an episode never depends on
        the ones before it: same seed, same commands, bit-identical trajectory.

        ``encounter`` (dynamic mode, a training curriculum): people are placed so that one
        walks into the parked robot within ENCOUNTER_S (still clear for START_CLEAR_S), when
        some placement of at most ENCOUNTER_REDRAWS gives that; otherwise as without it. With
        ``route`` (n, 2) [m], the robot's nominal position every ENCOUNTER_DT seconds from the
        start, the person walks into that moving point instead (the robot driving its route).
        ``self.encounter`` says whether it did. Without it the draws are exactly as before.
        """
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        if self._dirty:  # a fresh engine: no contact caches or warm starts from the past
            self._build()
        self._dirty = False
        c = self._cid
        self.episode += 1
        self.dr = self.randomize.sample(self.rng) if self.randomize is not None else Randomized()
        u = self.rng.uniform(0.0, 1.0, len(self.field.people))  # drawn in both modes
        paths = self.field.people if self.mode == "dynamic" else []
        lengths = Walkers(paths).lengths
        speed = np.full(len(paths), self.dr.people_speed_scale)
        self.walkers = Walkers(paths, u[: len(paths)] * lengths, speed)
        # No episode starts with a person about to walk into the parked robot (unavoidable at
        # 0.22 m/s): redraw where people are along their paths until the start stays clear.
        for _ in range(START_REDRAWS):
            if self.walkers.min_clearance((pose.x, pose.y), START_CLEAR_S) >= START_CLEAR_M:
                break
            self.walkers = Walkers(paths, self.rng.uniform(0.0, 1.0, len(paths)) * lengths, speed)
        self.encounter = False
        if encounter and len(paths):
            xy = (pose.x, pose.y)
            for _ in range(ENCOUNTER_REDRAWS):
                w = Walkers(paths, self.rng.uniform(0.0, 1.0, len(paths)) * lengths, speed)
                if w.min_clearance(xy, START_CLEAR_S) < START_CLEAR_M:
                    continue
                if route is None:
                    met = w.min_clearance(xy, ENCOUNTER_S, ENCOUNTER_DT) < ENCOUNTER_M
                else:
                    met = w.route_clearance(route, ENCOUNTER_DT) < ROUTE_ENCOUNTER_M
                if met:
                    self.walkers, self.encounter = w, True
                    break
        pb.changeDynamics(
            self.robot, -1, mass=self._base_mass * self.dr.mass_scale, physicsClientId=c
        )
        pb.changeDynamics(
            self.robot, SCAN_LINK, mass=self._scan_mass * self.dr.mass_scale, physicsClientId=c
        )
        for j in (LEFT, RIGHT):
            pb.changeDynamics(
                self.robot,
                j,
                lateralFriction=self.dr.wheel_friction,
                spinningFriction=0.001,
                rollingFriction=0.0,
                physicsClientId=c,
            )
        self.time = 0.0
        self._park_proxies()
        self._place(pose)
        self._update_proxies(pose.x, pose.y)
        self._move_people()
        self._wheel_target = [0.0, 0.0]  # slewed wheel surface speeds [m/s]
        self._odom = [pose.x, pose.y, pose.yaw]
        self._odom_twist = (0.0, 0.0)
        self._odom_start = pose
        self.contacts: list[ContactEvent] = []  # every contact onset this episode
        self._touching: set[tuple[str, int]] = set()

    def _place(self, pose: Pose2D) -> None:
        c = self._cid
        z = BASE_Z + self._ground_height(pose.x, pose.y)
        cy, sy = math.cos(pose.yaw), math.sin(pose.yaw)
        com = [
            pose.x + cy * COM_OFFSET[0] - sy * COM_OFFSET[1],
            pose.y + sy * COM_OFFSET[0] + cy * COM_OFFSET[1],
            z + COM_OFFSET[2],
        ]
        q = pb.getQuaternionFromEuler([0, 0, pose.yaw])
        pb.resetBasePositionAndOrientation(self.robot, com, q, physicsClientId=c)
        pb.resetBaseVelocity(self.robot, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        for j in (LEFT, RIGHT):
            pb.resetJointState(self.robot, j, 0.0, 0.0, physicsClientId=c)
        pb.setJointMotorControlArray(
            self.robot,
            [LEFT, RIGHT],
            pb.VELOCITY_CONTROL,
            targetVelocities=[0.0, 0.0],
            forces=[WHEEL_TORQUE, WHEEL_TORQUE],
            physicsClientId=c,
        )

    def _ground_height(self, x: float, y: float) -> float:
        if not self.uneven_ground:
            return 0.0
        z, cell = self._hf
        i = min(max(int(round((y + 1.0) / cell)), 0), z.shape[0] - 1)
        j = min(max(int(round((x + 1.0) / cell)), 0), z.shape[1] - 1)
        return float(z[i, j]) + 0.005

    def _move_people(self) -> None:
        if not self.people_ids:
            return
        pos = self.walkers.positions(self.time)
        for body, (x, y) in zip(self.people_ids, pos, strict=True):
            pb.resetBasePositionAndOrientation(
                body, [x, y, PERSON_HEIGHT_M / 2], [0, 0, 0, 1], physicsClientId=self._cid
            )

    # -- stepping -------------------------------------------------------------------------
    def step(self, v: float, w: float, dt: float = 0.1) -> list[ContactEvent]:
        """Drive at (v [m/s], w [rad/s]) for ``dt`` [s]; returns the contacts that began.

        A contact with one plant / stone / fence side / person is reported once when it begins
        (it was not touching at the end of the previous step).

        The command is clamped to 0.22 m/s and 2.84 rad/s; each wheel's speed is slewed at
        1 m/s^2 and driven with a torque limit, so the robot accelerates and can slip.
        """
        n = int(round(dt / self.physics_dt))
        if n < 1 or abs(n * self.physics_dt - dt) > 1e-9:
            raise ValueError(f"dt {dt} s is not a multiple of the physics step {self.physics_dt}")
        v = min(max(float(v), -V_LIMIT), V_LIMIT) if math.isfinite(v) else 0.0
        w = min(max(float(w), -W_LIMIT), W_LIMIT) if math.isfinite(w) else 0.0
        target = (v - w * WHEEL_SEPARATION / 2, v + w * WHEEL_SEPARATION / 2)
        c, robot = self._cid, self.robot
        self._dirty = True
        pose = self.true_pose()
        self._update_proxies(pose.x, pose.y)
        check = self._near_something(pose, dt)
        seen: dict[tuple[str, int], ContactEvent] = {}
        max_dv = WHEEL_ACCEL * self.physics_dt
        for _ in range(n):
            self._wheel_target = [
                cur + min(max(goal - cur, -max_dv), max_dv)
                for cur, goal in zip(self._wheel_target, target, strict=True)
            ]
            wl, wr = self._wheel_target[0] / WHEEL_RADIUS, self._wheel_target[1] / WHEEL_RADIUS
            pb.setJointMotorControlArray(
                robot,
                [LEFT, RIGHT],
                pb.VELOCITY_CONTROL,
                targetVelocities=[wl, wr],
                forces=[WHEEL_TORQUE, WHEEL_TORQUE],
                physicsClientId=c,
            )
            self.time += self.physics_dt
            self._move_people()
            pb.stepSimulation(physicsClientId=c)
            self._integrate_odometry()
            if check:
                for cp in pb.getContactPoints(bodyA=robot, physicsClientId=c):
                    kind = self._kinds.get(cp[2])
                    if kind is None:
                        continue  # the ground
                    if kind[0] == "plant":
                        kind = ("plant", self._proxy_plant[cp[2]])
                    if kind not in seen:
                        seen[kind] = ContactEvent(kind[0], kind[1], self.time, cp[6][0], cp[6][1])
        events = [e for k, e in seen.items() if k not in self._touching]  # onsets only
        self._touching = set(seen)
        self.contacts.extend(events)
        return events

    def _near_something(self, p: Pose2D, dt: float) -> bool:
        """Could the robot touch anything during the next ``dt`` [s]? (culls contact queries)"""
        reach = ROBOT_RADIUS + CONTACT_MARGIN + V_LIMIT * dt
        fm = self.field
        if min(p.x, p.y, fm.width - p.x, fm.height - p.y) < reach:
            return True
        if len(self._all_r):
            d = np.hypot(self._all_c[:, 0] - p.x, self._all_c[:, 1] - p.y) - self._all_r
            if d.min() < reach:
                return True
        if len(self.walkers):
            q = self.walkers.positions(self.time)
            d = np.hypot(q[:, 0] - p.x, q[:, 1] - p.y) - self.walkers.radii
            if d.min() < reach + self.walkers.speeds.max() * dt:
                return True
        return False

    def _integrate_odometry(self) -> None:
        js = pb.getJointStates(self.robot, [LEFT, RIGHT], physicsClientId=self._cid)
        wl, wr = js[0][1], js[1][1]
        if self.odom_noise > 0:
            e = self.rng.normal(0.0, self.odom_noise, 2)
            wl, wr = wl * (1 + e[0]), wr * (1 + e[1])
        v = WHEEL_RADIUS * (wl + wr) / 2
        w = WHEEL_RADIUS * (wr - wl) / WHEEL_SEPARATION
        x, y, th = self._odom
        mid = th + w * self.physics_dt / 2
        self._odom = [
            x + v * math.cos(mid) * self.physics_dt,
            y + v * math.sin(mid) * self.physics_dt,
            _wrap(th + w * self.physics_dt),
        ]
        self._odom_twist = (v, w)

    # -- truth ----------------------------------------------------------------------------
    def true_pose(self) -> Pose2D:
        """Ground-truth pose of base_link on the ground: x, y [m], yaw [rad]."""
        pos, q = pb.getBasePositionAndOrientation(self.robot, physicsClientId=self._cid)
        yaw = _yaw(q)
        cy, sy = math.cos(yaw), math.sin(yaw)
        return Pose2D(
            pos[0] - (cy * COM_OFFSET[0] - sy * COM_OFFSET[1]),
            pos[1] - (sy * COM_OFFSET[0] + cy * COM_OFFSET[1]),
            yaw,
        )

    def true_twist(self) -> tuple[float, float]:
        """Ground-truth (v forward [m/s], w yaw rate [rad/s]) of base_link."""
        lin, ang = pb.getBaseVelocity(self.robot, physicsClientId=self._cid)
        _, q = pb.getBasePositionAndOrientation(self.robot, physicsClientId=self._cid)
        yaw = _yaw(q)
        cy, sy = math.cos(yaw), math.sin(yaw)
        rx, ry = -(cy * COM_OFFSET[0]), -(sy * COM_OFFSET[0])  # COM -> base_link origin
        vx, vy = lin[0] - ang[2] * ry, lin[1] + ang[2] * rx
        return vx * cy + vy * sy, ang[2]

    def people_positions(self) -> np.ndarray:
        """(k, 2) people positions [m] now (k = 0 in static mode)."""
        return self.walkers.positions(self.time)

    def people_velocities(self) -> np.ndarray:
        """(k, 2) people velocities [m/s] now."""
        return self.walkers.velocities(self.time)

    # -- sensors --------------------------------------------------------------------------
    def scan_pose(self) -> tuple[float, float, float]:
        p = self.true_pose()
        return (
            p.x + math.cos(p.yaw) * SCAN_OFFSET[0],
            p.y + math.sin(p.yaw) * SCAN_OFFSET[0],
            p.yaw,
        )

    def scan(self, stamp: float) -> Scan:
        """A LaserScan in base_scan at ``stamp`` [s] (noise and dropout per config / DR)."""
        c, r = self._static_c, self._static_r
        if len(self.walkers):
            c = np.vstack([c, self.walkers.positions(self.time)])
            r = np.concatenate([r, self.walkers.radii])
        return self.lidar.scan(
            self.scan_pose(),
            c,
            r,
            self.field.size,
            stamp,
            rng=self.rng,
            noise_std=self.dr.lidar_noise_std,
            dropout=self.dr.lidar_dropout,
        )

    def beams_on_people(self) -> np.ndarray:
        """(k,) per walker, how many of the scan's beams (the configured count, no noise or
        dropout) hit that walker first, within range: 0 for someone the crops hide."""
        P = self.people_positions()
        if not len(P):
            return np.zeros(0, dtype=np.int64)
        x, y, yaw = self.scan_pose()
        cfg = self.lidar.config
        ang = cfg.beam_angles() + yaw
        R = self.walkers.radii
        c, r = np.vstack([self._static_c, P]), np.concatenate([self._static_r, R])
        first = cast_rays((x, y), ang, c, r, self.field.size, cfg.range_max)
        far = 1e4  # each walker alone, with the fence moved out of the way
        out = np.zeros(len(P), dtype=np.int64)
        for j in range(len(P)):
            t = cast_rays(
                (x + far, y + far),
                ang,
                P[j : j + 1] + far,
                R[j : j + 1],
                (2 * far,) * 2,
                cfg.range_max,
            )
            seen = np.isfinite(t) & np.isfinite(first)
            out[j] = int((np.abs(t[seen] - first[seen]) < 1e-9).sum())
        return out

    def odometry(self, stamp: float) -> Odometry:
        """Wheel odometry (odom frame = the field frame at reset): drifts with slip and noise."""
        x, y, th = self._odom
        v, w = self._odom_twist
        var = max(self.odom_noise, 1e-3) ** 2
        return Odometry(
            header=Header(stamp, "odom"),
            pose=Pose2D(x, y, th),
            v=v,
            w=w,
            pose_covariance=np.diag([var, var, 4 * var]),
            twist_covariance=np.diag([var * V_LIMIT**2, 1e-9, var * W_LIMIT**2]),
        )

    def imu(self, stamp: float) -> Imu:
        """IMU yaw rate [rad/s] with Gaussian noise ``imu_noise``."""
        _, ang = pb.getBaseVelocity(self.robot, physicsClientId=self._cid)
        wz = ang[2] + (self.rng.normal(0.0, self.imu_noise) if self.imu_noise > 0 else 0.0)
        return Imu(
            Header(stamp, "imu_link"), wz=float(wz), wz_variance=max(self.imu_noise, 1e-4) ** 2
        )

    def close(self) -> None:
        if self._cid is not None and self._cid >= 0:
            try:
                pb.disconnect(physicsClientId=self._cid)
            except pb.error:
                pass
            self._cid = -1

    def __enter__(self) -> FarmWorld:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass
