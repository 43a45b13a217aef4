"""A live rig on one machine: the harness's zenoh session, the followers' CAN buses, the
daemon processes, and injector processes started and stopped while the run goes on.

    with LiveRig(LiveConfig(world), workdir, specs=[DaemonSpec(3)]) as rig:
        result = rig.run(on_step)

Peer-to-peer by default: the harness listens on one loopback port and every daemon and
injector connects to it. With ``router`` (a zenoh router's endpoint, e.g. the one
``platoon-sim router`` opens) every session is a client of the router instead, which is how
a rig spreads vehicles over several machines (docs/usage.md, "Live runs").
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from types import TracebackType
from typing import Any

from onboard.runtime.beacon_wire import write_keys
from onboard.runtime.misbehaviour import ReportError, report_key, verify_report
from onboard.runtime.zenoh_config import ZenohConfig, free_loopback_port, open_session
from sim_harness.live.daemons import DaemonProcess, DaemonSpec, Transport
from sim_harness.live.harness import LiveConfig, LiveError, LiveWorld, RigKeys
from sim_harness.model.platoon import StepView
from sim_harness.model.result import RunResult


class LiveRig:
    def __init__(self, cfg: LiveConfig, workdir: Path, specs: list[DaemonSpec],
                 router: str | None = None, can_interface: str = "zenoh",
                 can_channels: dict[int, str] | None = None, auth: str | bool = "ecdsa",
                 listen: str | None = None) -> None:
        """``auth``: ``ecdsa`` (the default: a fresh platoon, an authority and a key and
        certificate per vehicle in ``pki_dir``), ``hmac`` (or True: fresh beacon keys,
        ``keys_path``) or ``none`` (or False); the harness signs each vehicle's beacons, the
        daemons and simulated vehicles take only beacons that verify. Unless ``none``, the
        CAN frames are authenticated too (fresh SecOC keys in ``secoc_path``): the sensors'
        frames and the mode commands each with their MAC frame. ``listen``: the
        harness's endpoint in peer mode (default: a free loopback port)."""
        import can

        if sorted(s.vehicle_id for s in specs) != sorted(cfg.defended):
            raise LiveError("one daemon spec per defended vehicle")
        self.cfg = cfg
        self.workdir = workdir
        workdir.mkdir(parents=True, exist_ok=True)
        self.keys_path: Path | None = None
        self.pki_dir: Path | None = None
        self.auth = {True: "hmac", False: "none"}.get(auth, auth)  # type: ignore[call-overload]
        vehicles = range(1, cfg.world.n_vehicles + 1)
        keys: RigKeys | dict[int, bytes] | None = None
        if self.auth == "hmac":
            keys = {v: os.urandom(32) for v in vehicles}
            self.keys_path = workdir / "beacon-keys.toml"
            write_keys(str(self.keys_path), keys)
            specs = [replace(s, beacon_keys=self.keys_path) for s in specs]
        elif self.auth == "ecdsa":
            from onboard.runtime.pki import (
                AUTHORITY_FILE,
                REVOCATION_FILE,
                TrustStore,
                load_signers,
                make_platoon,
            )

            self.pki_dir = workdir / "pki"
            make_platoon(self.pki_dir, vehicles)
            keys = RigKeys(load_signers(self.pki_dir, vehicles), TrustStore.load(
                self.pki_dir / AUTHORITY_FILE, [self.pki_dir], self.pki_dir / REVOCATION_FILE))
            specs = [replace(s, pki=self.pki_dir) for s in specs]
        elif self.auth != "none":
            raise LiveError(f"auth {auth!r} is none of ecdsa, hmac and none")
        # the vehicles' CAN buses: authenticated frames wherever beacons are (SecOC-style,
        # fresh keys per run), counter-only under "none"
        self.secoc_path: Path | None = None
        secoc_keys = None
        if self.auth != "none":
            from onboard.runtime.secoc import write_secoc_keys

            self.secoc_path = workdir / "can-keys.toml"
            secoc_keys = write_secoc_keys(str(self.secoc_path))
            specs = [replace(s, secoc_keys=self.secoc_path) for s in specs]
        if router is None:
            self.endpoint = listen or f"tcp/127.0.0.1:{free_loopback_port()}"
            self.session = open_session(ZenohConfig(listen=(self.endpoint,)))
            self.transport_mode = "peer"
        else:
            self.endpoint = router
            self.session = open_session(ZenohConfig(mode="client", connect=(router,)))
            self.transport_mode = "client"
        # the daemons' misbehaviour reports as they come, each verified as its reporter's
        self.reports: list[dict[str, Any]] = []
        self._verifier = None if keys is None else (keys.verifier if isinstance(keys, RigKeys)
                                                    else keys)
        self._report_sub = self.session.declare_subscriber(
            report_key(cfg.platoon, "*"), self._on_report)
        self.daemons: dict[int, DaemonProcess] = {}
        self.retired: list[DaemonProcess] = []  # killed or replaced
        self.injectors: list[subprocess.Popen[str]] = []
        self.buses: dict[int, Any] = {}
        self.world: LiveWorld | None = None
        try:
            channels = can_channels or {}
            for vid in cfg.defended:
                if can_interface == "zenoh":
                    self.buses[vid] = can.Bus(interface="zenoh", channel=f"vehicle{vid}",
                                              session=self.session)
                else:
                    self.buses[vid] = can.Bus(interface=can_interface, channel=channels[vid])
            self.world = LiveWorld(cfg, self.session, self.buses, keys, secoc_keys=secoc_keys)
            transport = Transport(self.transport_mode, (self.endpoint,), can_interface,
                                  tuple(sorted(channels.items())))
            for spec in specs:
                self.daemons[spec.vehicle_id] = DaemonProcess(spec, transport, workdir)
        except BaseException:
            self.close()
            raise

    def __enter__(self) -> LiveRig:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def run(self, on_step: Any = None, observer: Any = None) -> RunResult:
        """The world's run (:meth:`LiveWorld.run`), stopped with the daemons' log tails
        where one exits."""
        assert self.world is not None

        def hook(view: StepView) -> None:
            for vid, d in self.daemons.items():
                if not d.alive and not d.killed:
                    raise LiveError(f"the daemon of vehicle {vid} exited "
                                    f"(rc {d.proc.returncode}):\n{d.log_tail()}")
            if on_step is not None:
                on_step(view)

        try:
            return self.world.run(hook, observer)
        except LiveError as err:
            tails = "\n".join(f"--- vehicle {v}:\n{d.log_tail()}" for v, d in
                              self.daemons.items())
            raise LiveError(f"{err}\n{tails}") from err

    def insider_args(self) -> list[str]:
        """What makes ``platoon-attack`` an insider of this rig's platoon: the platoon's
        folder (it signs with the sender's own key) or the key file; none without auth."""
        if self.pki_dir is not None:
            return ["--certs", str(self.pki_dir)]
        if self.keys_path is not None:
            return ["--keys", str(self.keys_path)]
        return []

    def _on_report(self, sample: Any) -> None:
        """On zenoh's thread: a report verified (or why not), appended whole."""
        payload = sample.payload.to_bytes()
        entry: dict[str, Any] = {"wall_s": time.time(), "key": str(sample.key_expr)}
        try:
            body = verify_report(payload, self._verifier)
            obs = body.get("observation", {})
            entry.update(verified=self._verifier is not None, reporter=body.get("reporter"),
                         suspect=body.get("suspect"), generated_s=body.get("generated_s"),
                         checks_failed=obs.get("checks_failed"),
                         score=obs.get("detector", {}).get("score"),
                         beacons=len(body.get("evidence", {}).get("beacons", [])))
        except ReportError as err:
            entry.update(verified=False, error=str(err))
        self.reports.append(entry)

    def write_reports(self, path: Path) -> Path:
        """Every report so far, one JSON object a line."""
        import json

        path.write_text("".join(json.dumps(r) + "\n" for r in list(self.reports)))
        return path

    def start_injector(self, args: list[str], quiet: bool = True, insider: bool = True
                       ) -> subprocess.Popen[str]:
        """``platoon-attack`` with these arguments (after --connect and --mode). ``insider``
        (unless the arguments name credentials): it holds the sender's key, as the paper's
        attacker must when beacons are signed; else it is an outsider, whose forgeries the
        daemons refuse."""
        if insider and not {"--certs", "--keys"} & set(args):
            args = [*self.insider_args(), *args]
        cmd = [sys.executable, "-m", "sim_harness.live.injector", "--connect", self.endpoint,
               "--mode", self.transport_mode, *(["--quiet"] if quiet else []), *args]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True)
        self.injectors.append(proc)
        return proc

    def wait_attached(self, link: tuple[int, int], attached: bool = True,
                      timeout_s: float = 15.0) -> None:
        assert self.world is not None
        deadline = time.monotonic() + timeout_s
        while (link in self.world.medium.diverted()) != attached:
            if time.monotonic() > deadline:
                raise LiveError(f"the injector did not {'attach to' if attached else 'leave'}"
                                f" link {link[0]}:{link[1]} within {timeout_s:.0f} s")
            time.sleep(0.01)

    def kill_daemon(self, vehicle_id: int) -> None:
        self.daemons[vehicle_id].kill()

    def restart_daemon(self, vehicle_id: int, record_as: str | None = None) -> DaemonProcess:
        """A fresh process for a vehicle whose daemon was killed or stopped (its recording,
        if any, goes to ``record_as`` so the first one's is kept)."""
        old = self.daemons[vehicle_id]
        if old.alive:
            old.stop()
        workdir = old.workdir / (record_as or "restarted")
        new = DaemonProcess(replace(old.spec), old.transport, workdir)
        self.retired.append(old)
        self.daemons[vehicle_id] = new
        return new

    def stop_daemons(self) -> dict[int, dict[str, Any] | None]:
        return {vid: d.stop() for vid, d in self.daemons.items()}

    def close(self) -> None:
        for proc in self.injectors:
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
        for d in self.daemons.values():
            d.stop()
        if self.world is not None:
            self.world.close()
            self.world = None
        for bus in self.buses.values():
            bus.shutdown()
        self.buses = {}
        if self.session is not None:
            self._report_sub.undeclare()
            self.session.close()
            self.session = None
