"""A CiA 402 servo drive in cyclic synchronous position, built on python-canopen's LocalNode (an
independent CANopen stack: its SDO server and NMT slave) and the object dictionary mprd ships in
deploy/eds/mprd-cia402-csp.eds, on a socketcand server (mprd-can-hub) through python-can:

    python csp_drive.py HOST PORT CHANNEL EDS LOG NODE [NODE ...]

Each NODE is one axis. What mprd's driver asks of it, it does as CiA 301/402 define it:
- NMT: boot-up, then pre-operational; start, stop, pre-operational and the resets by command.
- PDOs as mapped by SDO into the object dictionary: RPDO1 (0x1400/0x1600) taken over at the next
  SYNC when synchronous, only while its COB-ID entry is valid and the node is operational;
  TPDO1 (0x1800/0x1A00, statusword and position) sent on every SYNC. A mapping entry written
  while its PDO's sub-index 0 is not 0 is refused (SDO abort 0x06040043).
- The CiA 402 state machine by controlword (shutdown, switch on, enable operation, disable
  voltage, quick stop, fault reset); modes 8 (CSP: the target interpolated linearly across one
  communication cycle period 0x1006) and 6 (homing methods 35 and 37: the current position is
  home, 0x607C; other methods end in homing error).
- The heartbeat consumer (0x1016:1): when the monitored node's heartbeat stops for longer than
  the consumer time, EMCY 0x8130, and from operation enabled a quick stop (quick stop active,
  braking at DECEL counts/s², then switch on disabled).

Every event goes to LOG as one JSON object per line: nmt and cia402 state changes, every SYNC
(with the target it took over, if any), heartbeat misses and standstills.
"""
import json
import struct
import sys
import threading
import time

import canopen
from canopen.sdo import SdoAbortedError

#: Quick stop deceleration (counts/s²).
DECEL = 2_000_000.0

STATUS = {
    "SWITCH ON DISABLED": 0x0040,
    "READY TO SWITCH ON": 0x0031,
    "SWITCHED ON": 0x0033,
    "OPERATION ENABLED": 0x0037,
    "QUICK STOP ACTIVE": 0x0017,
    "FAULT": 0x0018,
}


class Log:
    def __init__(self, path):
        self.file = open(path, "a", buffering=1)
        self.lock = threading.Lock()

    def write(self, **event):
        event["t"] = time.monotonic()
        with self.lock:
            self.file.write(json.dumps(event) + "\n")


class Axis:
    def __init__(self, network, node_id, eds, log):
        self.id = node_id
        self.log = log
        self.lock = threading.RLock()
        self.node = canopen.LocalNode(node_id, canopen.import_od(eds, node_id))
        network.add_node(self.node)
        self.network = network
        self.node.add_write_callback(self.on_write)
        self.node.add_read_callback(self.on_read)
        self.state = "SWITCH ON DISABLED"
        self.controlword = 0
        self.mode = 0
        self.target = 0
        self.pending = None
        # The motion: a segment (t0, p0, p1, duration) or a quick stop (t0, p0, v0).
        self.segment = (time.monotonic(), 0.0, 0.0, 0.0)
        self.braking = None
        self.offset = 0.0
        self.homing = "idle"
        self.heard = None
        self.nmt_state = None
        self.syncs = 0
        network.subscribe(0x080, self.on_sync)
        network.subscribe(0x200 + node_id, self.on_rpdo)
        network.subscribe(0x000, self.on_nmt)
        for producer in range(1, 128):
            network.subscribe(0x700 + producer, self.on_heartbeat)
        self.note_nmt()
        self.log.write(node=self.id, event="cia402", state=self.state)

    # The object dictionary as stored by the LocalNode.
    def od(self, index, sub, fmt):
        return struct.unpack("<" + fmt, self.node.get_data(index, sub))[0]

    def note_nmt(self):
        if self.node.nmt.state != self.nmt_state:
            self.nmt_state = self.node.nmt.state
            self.log.write(node=self.id, event="nmt", state=self.nmt_state)

    def on_nmt(self, can_id, data, timestamp):
        if len(data) != 2 or data[1] not in (0, self.id):
            return
        with self.lock:
            if data[0] in (0x81, 0x82):
                # A reset: boot-up, then pre-operational with the communication defaults.
                for index in (0x1016, 0x1017, 0x1400, 0x1600, 0x1800, 0x1A00):
                    self.node.data_store.pop(index, None)
                self.node.nmt.state = "INITIALISING"
                self.note_nmt()
                self.node.nmt.state = "PRE-OPERATIONAL"
                self.heard = None
                self.set_state("SWITCH ON DISABLED")
            self.note_nmt()

    def position(self, now):
        if self.braking is not None:
            t0, p0, v0 = self.braking
            tau = min(now - t0, abs(v0) / DECEL)
            sign = 1.0 if v0 >= 0 else -1.0
            return p0 + v0 * tau - sign * 0.5 * DECEL * tau * tau
        t0, p0, p1, duration = self.segment
        u = 1.0 if duration <= 0 else min(1.0, max(0.0, (now - t0) / duration))
        return p0 + (p1 - p0) * u

    def velocity(self, now):
        if self.braking is not None:
            t0, _, v0 = self.braking
            left = abs(v0) - DECEL * (now - t0)
            return 0.0 if left <= 0 else left * (1.0 if v0 >= 0 else -1.0)
        t0, p0, p1, duration = self.segment
        return 0.0 if duration <= 0 or now - t0 >= duration else (p1 - p0) / duration

    def hold(self, now):
        p = self.position(now)
        self.braking = None
        self.segment = (now, p, p, 0.0)

    def reported(self, now):
        return int(round(self.position(now) + self.offset))

    def set_state(self, state):
        if state != self.state:
            now = time.monotonic()
            if state == "OPERATION ENABLED" or STATUS[self.state] & 0x4 == 0 or state in ("SWITCH ON DISABLED", "FAULT"):
                if self.braking is None or state != "QUICK STOP ACTIVE":
                    self.hold(now)
            self.state = state
            self.log.write(node=self.id, event="cia402", state=state)

    def statusword(self, now):
        sw = STATUS[self.state] | 0x0200
        if self.mode == 6:
            if self.homing == "attained":
                sw |= (1 << 12) | (1 << 10)
            elif self.homing == "error":
                sw |= (1 << 13) | (1 << 10)
        elif self.mode == 8 and self.state == "OPERATION ENABLED":
            sw |= 1 << 12
        return sw

    def apply_controlword(self, cw):
        previous, self.controlword = self.controlword, cw
        s = self.state
        shutdown = cw & 0x87 == 0x06
        switch_on = cw & 0x8F == 0x07
        enable = cw & 0x8F == 0x0F
        disable_voltage = cw & 0x82 == 0x00
        quick_stop = cw & 0x86 == 0x02
        if s == "FAULT":
            if cw & 0x80 and not previous & 0x80:
                self.set_state("SWITCH ON DISABLED")
        elif s == "SWITCH ON DISABLED" and shutdown:
            self.set_state("READY TO SWITCH ON")
        elif s == "READY TO SWITCH ON" and enable:
            self.set_state("SWITCHED ON")
            self.set_state("OPERATION ENABLED")
        elif s == "READY TO SWITCH ON" and switch_on:
            self.set_state("SWITCHED ON")
        elif s == "SWITCHED ON" and enable:
            self.set_state("OPERATION ENABLED")
        elif s == "OPERATION ENABLED" and switch_on:
            self.set_state("SWITCHED ON")
        elif s in ("SWITCHED ON", "OPERATION ENABLED") and shutdown:
            self.set_state("READY TO SWITCH ON")
        elif s == "OPERATION ENABLED" and quick_stop:
            self.quick_stop(time.monotonic())
        elif s in ("READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED", "QUICK STOP ACTIVE") and (
            disable_voltage or quick_stop
        ):
            self.set_state("SWITCH ON DISABLED")
        if (
            self.state == "OPERATION ENABLED"
            and self.mode == 6
            and cw & 0x10
            and not previous & 0x10
        ):
            method = self.od(0x6098, 0, "b")
            if method in (35, 37):
                now = time.monotonic()
                self.hold(now)
                self.offset = self.od(0x607C, 0, "i") - self.position(now)
                self.homing = "attained"
            else:
                self.homing = "error"
            self.log.write(node=self.id, event="homing", method=method, result=self.homing)

    def quick_stop(self, now):
        self.braking = (now, self.position(now), self.velocity(now))
        self.set_state("QUICK STOP ACTIVE")

    def on_write(self, index, subindex, od, data, **kwargs):
        with self.lock:
            if index in (0x1600, 0x1A00) and subindex > 0 and self.od(index, 0, "B") != 0:
                raise SdoAbortedError(0x06040043)
            if index == 0x6040:
                self.apply_controlword(struct.unpack("<H", data)[0])
            elif index == 0x6060:
                mode = struct.unpack("<b", data)[0]
                if mode not in (6, 8):
                    raise SdoAbortedError(0x06090030)
                self.mode = mode
                self.homing = "idle"
                self.hold(time.monotonic())
            elif index == 0x607A:
                self.target = struct.unpack("<i", data)[0]
            elif index == 0x1016:
                self.heard = None

    def on_read(self, index, subindex, od, **kwargs):
        now = time.monotonic()
        with self.lock:
            if index == 0x6041:
                return self.statusword(now)
            if index == 0x6064:
                return self.reported(now)
            if index == 0x6061:
                return self.mode
            if index == 0x6040:
                return self.controlword
            if index == 0x607A:
                return self.target
        return None

    def rpdo_valid(self):
        cob = self.od(0x1400, 1, "I")
        mapping = [self.od(0x1600, s, "B" if s == 0 else "I") for s in range(3)]
        return cob & 0x80000000 == 0 and mapping == [2, 0x60400010, 0x607A0020]

    def on_rpdo(self, can_id, data, timestamp):
        with self.lock:
            if self.node.nmt.state != "OPERATIONAL" or not self.rpdo_valid() or len(data) != 6:
                return
            cw, target = struct.unpack("<Hi", bytes(data))
            if self.od(0x1400, 2, "B") <= 240:
                self.pending = (cw, target)
            else:
                self.target = target
                self.apply_controlword(cw)

    def on_sync(self, can_id, data, timestamp):
        now = time.monotonic()
        with self.lock:
            self.note_nmt()
            if self.node.nmt.state != "OPERATIONAL":
                return
            tpdo = [self.od(0x1A00, s, "B" if s == 0 else "I") for s in range(3)]
            cob = self.od(0x1800, 1, "I")
            if tpdo == [2, 0x60410010, 0x60640020] and cob & 0x80000000 == 0 and self.od(0x1800, 2, "B") == 1:
                payload = struct.pack("<Hi", self.statusword(now), self.reported(now))
                self.network.send_message(cob & 0x7FF, payload)
            self.syncs += 1
            taken = self.pending
            self.pending = None
            if taken is not None:
                self.target = taken[1]
                self.apply_controlword(taken[0])
            if self.state == "OPERATION ENABLED" and self.mode == 8 and self.braking is None:
                period = self.od(0x1006, 0, "I") * 1e-6
                self.segment = (now, self.position(now), self.target - self.offset, period)
            self.log.write(
                node=self.id,
                event="sync",
                n=self.syncs,
                target=None if taken is None else taken[1],
                state=self.state,
                mode=self.mode,
            )

    def on_heartbeat(self, can_id, data, timestamp):
        entry = self.od(0x1016, 1, "I")
        if (entry >> 16) & 0x7F == can_id - 0x700 and entry & 0xFFFF:
            with self.lock:
                self.heard = time.monotonic()

    def watch(self, now):
        """The heartbeat consumer, and the standstill that ends a quick stop (every 0.5 ms)."""
        with self.lock:
            entry = self.od(0x1016, 1, "I")
            ms = entry & 0xFFFF
            if self.heard is not None and ms and now - self.heard > ms / 1000.0:
                silence = now - self.heard
                self.heard = None
                self.node.emcy.send(0x8130, 0x11)
                moving = self.velocity(now)
                self.log.write(node=self.id, event="heartbeat_miss", consumer_ms=ms, silence_ms=silence * 1e3,
                               from_counts_per_s=moving, state=self.state)
                if self.state == "OPERATION ENABLED":
                    self.quick_stop(now)
                    self.stopping_since_heard = now - silence
            if self.state == "QUICK STOP ACTIVE" and self.braking is not None and self.velocity(now) == 0.0:
                since = getattr(self, "stopping_since_heard", None)
                self.log.write(node=self.id, event="standstill",
                               after_heartbeat_ms=None if since is None else (now - since) * 1e3)
                self.hold(now)
                self.set_state("SWITCH ON DISABLED")


def main():
    host, port, channel, eds, log_path = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4], sys.argv[5]
    nodes = [int(n) for n in sys.argv[6:]]
    log = Log(log_path)
    network = canopen.Network()
    # TCP_NODELAY: without it Nagle's algorithm holds the TPDOs of one SYNC back for the hub's
    # delayed acknowledgement (up to 40 ms), and the node sees them a cycle late.
    network.connect(interface="socketcand", host=host, port=port, channel=channel, tcp_tune=True)
    axes = [Axis(network, n, eds, log) for n in nodes]
    for a in axes:
        # Power-on: boot-up, then pre-operational (CiA 301).
        a.node.nmt.state = "INITIALISING"
        a.note_nmt()
        a.node.nmt.state = "PRE-OPERATIONAL"
        a.note_nmt()
    print(f"csp_drive: nodes {nodes} on socketcand {host}:{port} {channel}", flush=True)
    try:
        while True:
            time.sleep(0.0005)
            now = time.monotonic()
            for a in axes:
                a.watch(now)
    except KeyboardInterrupt:
        pass
    finally:
        network.disconnect()


if __name__ == "__main__":
    main()
