"""Start and stop PX4 SITL itself (a build outside the repository: PX4_BUILD_DIR or `--px4 DIR`).

`Px4Sitl` is an async context manager: entering starts `bin/px4` in a fresh working folder with an
instance number free on this machine, the airframe's environment and the parameters as
`PX4_PARAM_<NAME>=value` (BENCH_PARAMS, FAILSAFE_PARAMS, then the caller's), its console output
in `px4.log` there, and returns once PX4 is ready (SIH: "Ready for takeoff!"; an airframe flown by
an external simulator: its startup script done, see `Airframe.ready_text`); leaving stops it
(the `before_stop` callbacks, then SIGTERM to its process group, SIGKILL after `stop_timeout_s`).
An external simulator must listen on TCP 4560+N before PX4 starts: `reserve()` picks the instance
first. For such an airframe PX4 also gets a status link to 127.0.0.1:19410+N (CURRENT_MODE,
EXTENDED_SYS_STATE, HEARTBEAT), as SIH has its display link there. An atexit hook and
PR_SET_PDEATHSIG stop it as well when the caller forgets or dies, so a test or a Ctrl-C never
leaves a PX4 running. Ports follow from the instance N
(`Px4Ports`, PX4's `etc/init.d-posix/px4-rc.mavlink`). Nothing here depends on groundstation/.
"""

from __future__ import annotations

import asyncio
import atexit
import ctypes
import fcntl
import os
import select
import shutil
import signal
import socket
import struct
import subprocess
import tempfile
import time
import weakref
from dataclasses import dataclass
from pathlib import Path

BUILD_ENV = "PX4_BUILD_DIR"
LOG_NAME = "px4.log"
READY_TEXT = "Ready for takeoff!"  # commander, once it could arm for a take-off (SITL builds only)
# rcS's end (its last lines run after the first HIL_SENSOR, which it blocks on). Not "Ready for
# takeoff!": in a mocap lab that needs a position, which the ground station's ODOMETRY gives later.
STARTUP_DONE_TEXT = "Startup script returned successfully"
MAX_INSTANCE = 9  # from 10 on, PX4 sends every offboard link to the same port 14549
# Tried from the top: the built-in sim-vehicle and the demo send to 14540 + k - 1 by default, and
# twice one of them, started after the check below, reached a ground station flying instance 0 as
# its vehicle (same sysid 1): the daemon took the simulator's "disarmed" for a landing.
INSTANCE_ORDER = tuple(range(MAX_INSTANCE, -1, -1))
PX4_LOCK = "/tmp/px4_lock-{n}"  # PX4's own lock (platforms/posix/src/px4/common/main.cpp), held while it runs
LAUNCH_LOCK = "/tmp/px4-sitl-launcher-{n}.lock"  # ours: two launchers never pick the same instance
PR_SET_PDEATHSIG = 1
QUIET_LISTEN_S = 0.3  # a simulator streams ~100 datagrams a second: silence this long means nobody
_FLOCK = "hhqqi4x"  # struct flock on 64-bit Linux: type, whence, start, len, pid (32 bytes)

# what lets PX4 arm on a bench: no RC, no GNSS needed, no battery or ESC checks, no RC/datalink failsafe
BENCH_PARAMS: dict[str, float] = {
    "COM_ARM_WO_GPS": 2, "COM_RC_IN_MODE": 4, "COM_RCL_EXCEPT": 4, "NAV_RCL_ACT": 0, "NAV_DLL_ACT": 0,
    "CBRK_SUPPLY_CHK": 894281, "COM_ARM_CHK_ESCS": 0,
}
# A motion-capture lab: no GNSS; EKF2 fuses the ground station's ODOMETRY (EKF2_EV_CTRL 15: position,
# velocity, yaw, and height, with vision the height reference EKF2_HGT_REF 3).
MOCAP_LAB_PARAMS: dict[str, float] = {"SYS_HAS_GPS": 0, "EKF2_GPS_CTRL": 0, "EKF2_EV_CTRL": 15, "EKF2_HGT_REF": 3}
# Offboard loss lands (4), as the ground station's link-loss failsafe expects. PX4's default (0,
# position mode) needs RC and otherwise falls back to NAV_RCL_ACT, which the bench set disables:
# the action is then none, PX4 stays in OFFBOARD on its last body-rate setpoint and SIH tumbled
# to the ground, still armed (commander/failsafe/failsafe.cpp, fromOffboardLossActParam).
FAILSAFE_PARAMS: dict[str, float] = {"COM_OBL_RC_ACT": 4}


class Px4Error(RuntimeError):
    """PX4 could not be found, started or made ready; the message is one line meant for a user."""


@dataclass(frozen=True)
class Airframe:
    name: str
    sim_model: str  # PX4_SIM_MODEL
    autostart: int  # PX4_SYS_AUTOSTART: the airframe file etc/init.d-posix/airframes/<autostart>_*
    simulator: str | None = None  # PX4_SIMULATOR: "sihsim" = PX4's own physics in the process

    @property
    def is_sih(self) -> bool:
        return self.simulator == "sihsim"

    @property
    def ready_text(self) -> str:
        return READY_TEXT if self.is_sih else STARTUP_DONE_TEXT

    def environment(self) -> dict[str, str]:
        env = {"PX4_SIM_MODEL": self.sim_model, "PX4_SYS_AUTOSTART": str(self.autostart)}
        if self.simulator:
            env["PX4_SIMULATOR"] = self.simulator
        return env


AIRFRAMES = {
    "sih": Airframe("sih", "sihsim_quadx", 10040, "sihsim"),
    # simulator_mavlink: PX4 connects over TCP to 4560+N and waits for an external simulator there
    "none_iris": Airframe("none_iris", "none_iris", 10016),
}


def airframe(spec: str) -> Airframe:
    """A known name (sih, none_iris) or MODEL:AUTOSTART[:SIMULATOR], e.g. sihsim_quadx:10040:sihsim."""
    if spec in AIRFRAMES:
        return AIRFRAMES[spec]
    model, _, rest = spec.partition(":")
    autostart, _, simulator = rest.partition(":")
    if not model or not autostart.isdigit():
        raise Px4Error(f"airframe {spec!r}: expected one of {', '.join(AIRFRAMES)} or MODEL:AUTOSTART[:SIMULATOR]")
    return Airframe(spec, model, int(autostart), simulator or None)


@dataclass(frozen=True)
class Px4Ports:
    """UDP/TCP ports of PX4 instance N (PX4 binds the *_local ones, sends to the others on 127.0.0.1)."""

    instance: int

    @property
    def offboard_udp(self) -> int:
        """14540+N: PX4's offboard/API link sends here; a ground station listens (udpin)."""
        return 14540 + self.instance

    @property
    def offboard_local_udp(self) -> int:
        return 14580 + self.instance

    @property
    def gcs_udp(self) -> int:
        """14550 for every instance: the GCS link (QGroundControl)."""
        return 14550

    @property
    def gcs_local_udp(self) -> int:
        return 18570 + self.instance

    @property
    def display_udp(self) -> int:
        """19410+N: SIH's display link (HIL_STATE_QUATERNION, HIL_ACTUATOR_CONTROLS), or with an
        external simulator the status link (CURRENT_MODE, EXTENDED_SYS_STATE)."""
        return 19410 + self.instance

    @property
    def display_local_udp(self) -> int:
        return 19450 + self.instance

    @property
    def simulator_tcp(self) -> int:
        """4560+N: where a non-SIH PX4 connects to its external simulator."""
        return 4560 + self.instance

    def udp_ports_used(self) -> tuple[int, ...]:
        """Every UDP port this instance binds or sends to on its own (14550 is shared by all)."""
        n = self.instance
        return (self.offboard_udp, self.offboard_local_udp, self.gcs_local_udp, self.display_udp,
                self.display_local_udp, 14280 + n, 13030 + n)  # + payload and gimbal links


def find_build(path: str | os.PathLike | None = None) -> Path:
    """The PX4 build folder (holds bin/px4 and etc/): `path`, else $PX4_BUILD_DIR."""
    raw = str(path) if path else os.environ.get(BUILD_ENV, "")
    if not raw:
        raise Px4Error(f"no PX4 build given: pass --px4 DIR or set {BUILD_ENV} (PX4-Autopilot's build/px4_sitl_default)")
    build = Path(raw).expanduser().resolve()
    if not build.is_dir():
        raise Px4Error(f"PX4 build folder {build} does not exist")
    if not os.access(build / "bin" / "px4", os.X_OK) or not (build / "etc" / "init.d-posix" / "rcS").is_file():
        raise Px4Error(f"{build} is not a PX4 SITL build (no bin/px4 or etc/init.d-posix/rcS; "
                       f"`make px4_sitl_default` in PX4-Autopilot makes build/px4_sitl_default)")
    return build


def _px4_lock_held(n: int) -> bool:
    """Whether a PX4 runs as instance n (it holds a write lock on /tmp/px4_lock-n)."""
    try:
        fd = os.open(PX4_LOCK.format(n=n), os.O_RDONLY)
    except FileNotFoundError:
        return False  # PX4 deletes it on a clean exit
    try:
        query = struct.pack(_FLOCK, fcntl.F_WRLCK, os.SEEK_SET, 0, 0, 0)
        return struct.unpack(_FLOCK, fcntl.fcntl(fd, fcntl.F_GETLK, query))[0] != fcntl.F_UNLCK
    finally:
        os.close(fd)


def _udp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _udp_quiet(ports: tuple[int, ...], listen_s: float = QUIET_LISTEN_S) -> bool:
    """Whether nothing arrives on these ports for `listen_s`: a simulated vehicle already sending to
    14540 + N (sim-vehicle's default port is PX4's 14540) would reach the ground station flying
    this PX4 as a second vehicle with the same sysid."""
    socks = []
    try:
        for port in ports:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            socks.append(s)
            s.bind(("127.0.0.1", port))
        readable, _, _ = select.select(socks, [], [], listen_s)
        return not readable
    except OSError:
        return False
    finally:
        for s in socks:
            s.close()


def _tcp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _reserve(n: int, simulator_tcp: bool = False) -> int | None:
    """Our launch lock on instance n (an fd, held until PX4 is stopped), or None if n is taken
    (with `simulator_tcp`, also when another simulator listens on its TCP 4560+n)."""
    fd = os.open(LAUNCH_LOCK.format(n=n), os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    ports = Px4Ports(n)
    if _px4_lock_held(n) or not all(_udp_free(p) for p in ports.udp_ports_used()) \
            or (simulator_tcp and not _tcp_free(ports.simulator_tcp)) \
            or not _udp_quiet((ports.offboard_udp, ports.display_udp)):
        os.close(fd)  # a PX4 started by hand, someone listening on its ports or sending to them
        return None
    return fd


_LIBC = ctypes.CDLL(None, use_errno=True)  # loaded here: a forked child must not dlopen


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM when the thread that started it ends, even by SIGKILL
    (so start PX4 from the thread that outlives it: the event loop's)."""
    _LIBC.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


_RUNNING: "weakref.WeakSet[Px4Sitl]" = weakref.WeakSet()


@atexit.register
def _stop_all() -> None:
    for px4 in list(_RUNNING):
        px4.stop_now()


class Px4Sitl:
    """One PX4 SITL process. `async with Px4Sitl(...) as px4:` → `px4.ports`, `px4.log_path`."""

    def __init__(self, build: str | os.PathLike | None = None, frame: Airframe | str = "sih",
                 params: dict[str, float | int | str] | None = None, instance: int | None = None,
                 workdir: str | os.PathLike | None = None, ready_timeout_s: float = 60.0,
                 stop_timeout_s: float = 5.0, speed_factor: float | None = None,
                 before_stop: list | None = None):
        self.build = find_build(build)
        self.airframe = airframe(frame) if isinstance(frame, str) else frame
        self.params = {**BENCH_PARAMS, **FAILSAFE_PARAMS, **(params or {})}
        self._asked_instance = instance
        # a temporary folder is removed at stop (kept if PX4 failed to start); a given one is kept
        self._own_workdir = workdir is None
        self._failed = False
        self._workdir_arg = workdir
        self.ready_timeout_s = ready_timeout_s
        self.stop_timeout_s = stop_timeout_s
        # PX4_SIM_SPEED_FACTOR: SIH's wall-clock interval per 4 ms step is 4 ms / factor (sih.cpp)
        self.speed_factor = speed_factor
        # called (no arguments) before PX4 gets its SIGTERM: a lockstep simulator must keep its clock going
        self.before_stop = list(before_stop or [])
        self.ports: Px4Ports | None = None
        self.workdir: Path | None = None
        self.proc: subprocess.Popen | None = None
        self._lock_fd: int | None = None
        self._log = None

    @property
    def log_path(self) -> Path:
        return self.workdir / LOG_NAME

    # ---- start ------------------------------------------------------------------------------
    def reserve(self) -> Px4Ports:
        """Pick a free instance (and hold it) without starting PX4: its ports, for a simulator that
        must listen before PX4 starts."""
        if self.ports is None:
            self._pick_instance()
        return self.ports

    def start(self) -> None:
        """Spawn PX4 (returns at once; `wait_ready` waits for it)."""
        self.reserve()
        if self._own_workdir:
            self.workdir = Path(tempfile.mkdtemp(prefix=f"px4-sitl-{self.ports.instance}-"))
        else:
            self.workdir = Path(self._workdir_arg).resolve()
            self.workdir.mkdir(parents=True, exist_ok=True)
            if any(self.workdir.iterdir()):  # PX4 keeps parameters there: an old run would leak into this one
                self._release()
                raise Px4Error(f"PX4 working folder {self.workdir} is not empty")
        env = {k: v for k, v in os.environ.items() if not k.startswith("PX4_")}  # only what this run says
        env.update(self.airframe.environment())
        if self.speed_factor is not None:
            env["PX4_SIM_SPEED_FACTOR"] = repr(float(self.speed_factor))
        env.update({f"PX4_PARAM_{name}": str(value) for name, value in self.params.items()})
        etc = self.build / "etc"
        cmd = [str(self.build / "bin" / "px4"), "-d", "-i", str(self.ports.instance), "-w", str(self.workdir),
               "-s", "etc/init.d-posix/rcS", str(etc)]
        self._log = open(self.log_path, "wb")
        # its own session: a Ctrl-C in the terminal reaches the caller only, who then lands and stops PX4
        self.proc = subprocess.Popen(cmd, cwd=self.workdir, env=env, stdin=subprocess.DEVNULL, stdout=self._log,
                                     stderr=subprocess.STDOUT, start_new_session=True, preexec_fn=_die_with_parent)
        _RUNNING.add(self)

    def _pick_instance(self) -> None:
        candidates = [self._asked_instance] if self._asked_instance is not None else INSTANCE_ORDER
        for n in candidates:
            if not 0 <= n <= MAX_INSTANCE:
                raise Px4Error(f"PX4 instance {n}: expected 0..{MAX_INSTANCE}")
            fd = _reserve(n, simulator_tcp=not self.airframe.is_sih)
            if fd is not None:
                self._lock_fd, self.ports = fd, Px4Ports(n)
                return
        which = f"instance {self._asked_instance} is" if self._asked_instance is not None else "all instances 0..9 are"
        raise Px4Error(f"PX4 {which} busy on this machine (a PX4 running, or its UDP ports in use)")

    async def wait_ready(self) -> None:
        """Until PX4 logged READY_TEXT; Px4Error (with its last log line) if it exits or times out."""
        deadline = time.monotonic() + self.ready_timeout_s
        problem = None
        while problem is None:
            text = self.log_text()
            if self.airframe.ready_text in text:
                unknown = [name for name in self.params if f"Parameter {name} not found" in text]
                if not unknown:
                    if not self.airframe.is_sih:
                        await self._start_status_link()
                    return
                problem = f"PX4 has no parameter {', '.join(unknown)}"
            elif self.proc.poll() is not None:
                problem = f"PX4 exited with code {self.proc.returncode} before it was ready: {_last_line(text)}"
            elif time.monotonic() > deadline:
                problem = f"PX4 not ready after {self.ready_timeout_s:.0f} s: {_last_line(text)}"
                if not self.airframe.is_sih:
                    problem += f" (airframe {self.airframe.name} waits for its simulator on TCP {self.ports.simulator_tcp})"
            else:
                await asyncio.sleep(0.1)
        self._failed = True  # its working folder stays, for the log
        raise Px4Error(f"{problem} (log {self.log_path})")

    async def _start_status_link(self) -> None:
        """PX4's mode and landed state to 127.0.0.1:19410+N (for the truth log), with PX4's own
        client commands (`px4-mavlink --instance N`, the shell rcS runs them in)."""
        p = self.ports
        local, remote = str(p.display_local_udp), str(p.display_udp)
        client = [str(self.build / "bin" / "px4-mavlink"), "--instance", str(p.instance)]
        for args in (["start", "-u", local, "-r", "100000", "-m", "custom", "-o", remote],
                     ["stream", "-u", local, "-s", "CURRENT_MODE", "-r", "50"],
                     ["stream", "-u", local, "-s", "EXTENDED_SYS_STATE", "-r", "10"]):
            proc = await asyncio.create_subprocess_exec(*client, *args, cwd=self.workdir, stdout=self._log,
                                                        stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
            if await proc.wait() != 0:
                self._failed = True
                raise Px4Error(f"px4-mavlink {' '.join(args)} failed (log {self.log_path})")

    def log_text(self) -> str:
        return self.log_path.read_text(errors="replace") if self.workdir is not None and self.log_path.exists() else ""

    async def __aenter__(self) -> "Px4Sitl":
        self.start()
        try:
            await self.wait_ready()
        except BaseException:
            await self.stop()
            raise
        return self

    async def __aexit__(self, *exc) -> None:
        await self.stop()

    # ---- stop -------------------------------------------------------------------------------
    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    async def stop(self) -> int | None:
        """SIGTERM to PX4's process group, SIGKILL after stop_timeout_s; its exit code (None if never
        started: a reserved instance is released)."""
        if self.proc is None:
            self._release()
            return None
        if self.proc.poll() is None:
            for callback in self.before_stop:
                callback()
            self._signal(signal.SIGTERM)
            deadline = time.monotonic() + self.stop_timeout_s
            while self.proc.poll() is None and time.monotonic() < deadline:
                await asyncio.sleep(0.05)
        return self._finish()

    def stop_now(self) -> int | None:
        """`stop` without an event loop (atexit, a test's finally): blocks up to stop_timeout_s."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self._signal(signal.SIGTERM)
            try:
                self.proc.wait(self.stop_timeout_s)
            except subprocess.TimeoutExpired:
                pass
        return self._finish()

    def _finish(self) -> int:
        if self.proc.poll() is None:
            self._signal(signal.SIGKILL)
            self.proc.wait()
        _RUNNING.discard(self)
        self._release()
        return self.proc.returncode

    def _signal(self, sig: int) -> None:
        try:
            os.killpg(self.proc.pid, sig)  # PX4 and the rcS shell it runs (its own session: pgid = pid)
        except ProcessLookupError:
            pass

    def _release(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None
        if self._own_workdir and not self._failed and self.workdir is not None and self.proc is not None:
            shutil.rmtree(self.workdir, ignore_errors=True)


def _last_line(text: str) -> str:
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return lines[-1] if lines else "no output"
