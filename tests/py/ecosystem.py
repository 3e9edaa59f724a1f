"""mprd seen by clients mprd did not write, for the integration tests.

  ecosystem.py inspect ENDPOINT FLEET SCHEMA_DIR SECONDS
      The stock Zenoh client (eclipse-zenoh): a default `get` on status/*, and every sample on
      mprd/FLEET/** for SECONDS; JSON samples are validated against deploy/schemas (jsonschema).
  ecosystem.py mcap FILE.mcap DRIVE.csv|-
      mcap + mcap-ros2-support decode every message; the counts and values are compared with
      drive.csv (not for `-`).
  ecosystem.py mcap-own FILE.mcap DRIVE.csv
      robots on their own paths: every robot's frame moves on /tf where drive.csv puts it.
  ecosystem.py ros2 ENDPOINT SECONDS VX W
      rosbags' CDR and type hashes: publish geometry_msgs/msg/Twist on rmw_zenoh's cmd_vel key
      for SECONDS, read nav_msgs/msg/Odometry from its odom key, list the ROS 2 graph's
      liveliness tokens.

  ecosystem.py service ENDPOINT NAME
      A ROS 2 service call as rmw_zenoh makes it (rosbags' CDR): std_srvs/srv/Trigger on NAME,
      the response and the reply's attachment.
  ecosystem.py rest URL
      urllib's GET of URL (zenohd's REST plugin), the JSON it returns.
  ecosystem.py count ENDPOINT KEYEXPR SECONDS
      The stock Zenoh client counts the samples on KEYEXPR for SECONDS (or until SIGTERM), by
      key; prints "ready" once subscribed.

Each prints one JSON object on stdout; the Rust test asserts on it.
"""
import csv
import json
import os
import sys
import time

import zenoh


def session(endpoint):
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps("client"))
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", "[]")
    return zenoh.open(c)


def inspect(endpoint, fleet, schema_dir, seconds):
    import jsonschema

    schemas = {}
    for name in os.listdir(schema_dir):
        if name.endswith(".json"):
            with open(os.path.join(schema_dir, name)) as f:
                schemas[name[:-5]] = json.load(f)

    def validate(encoding, payload):
        """The JSON type named by an encoding `application/json;mprd.<Type>`, validated."""
        schema_name = encoding.split(";", 1)[1].removeprefix("mprd.") if ";" in encoding else ""
        value = json.loads(payload)
        if schema_name not in schemas:
            return f"no schema {schema_name!r}"
        try:
            jsonschema.validate(value, schemas[schema_name])
        except jsonschema.ValidationError as e:
            return f"{schema_name}: {e.message}"
        return None

    out = {"status": [], "samples": {}, "errors": []}
    with session(endpoint) as s:
        time.sleep(0.3)
        for reply in s.get(f"mprd/{fleet}/status/*", timeout=3.0):
            if reply.ok is None:
                out["errors"].append("error reply")
                continue
            sample = reply.ok
            enc = str(sample.encoding)
            entry = {"key": str(sample.key_expr), "encoding": enc}
            try:
                entry["robot"] = json.loads(sample.payload.to_bytes())["robot"]
                entry["invalid"] = validate(enc, sample.payload.to_bytes())
            except Exception as e:
                entry["invalid"] = f"not JSON: {e}"
            out["status"].append(entry)
        samples = out["samples"]

        def on_sample(sample):
            key, enc = str(sample.key_expr), str(sample.encoding)
            entry = samples.setdefault(key, {"encoding": enc, "count": 0, "invalid": None})
            entry["count"] += 1
            # The first samples of each key are validated; validating all would make this a slow
            # subscriber, which mprd's publishers (congestion control Drop) leave behind.
            if enc.startswith("application/json") and entry["invalid"] is None and entry["count"] <= 3:
                try:
                    entry["invalid"] = validate(enc, sample.payload.to_bytes())
                except Exception as e:
                    entry["invalid"] = f"not JSON: {e}"

        sub = s.declare_subscriber(f"mprd/{fleet}/**", on_sample)
        time.sleep(seconds)
        sub.undeclare()
    print(json.dumps(out))


def check_mcap(path, csv_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    import math
    import tempfile

    import yourdfpy

    counts, schemas = {}, {}
    cmd, odom, joints = {}, {}, {}
    nan_positions, urdfs, tf_static, diagnostics = 0, {}, [], {"count": 0, "names": [], "levels": []}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        fleet = None
        for channel in reader.get_summary().channels.values():
            if channel.topic.endswith("/cmd"):
                fleet = channel.topic[: -len("/cmd")]
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        # Latched channels as rosbag2 marks them: offered QoS with durability transient local (1).
        latched = sorted(c.topic for c in reader.get_summary().channels.values()
                         if "durability: 1" in c.metadata.get("offered_qos_profiles", ""))
        attachments = {a.name: len(a.data) for a in reader.iter_attachments()}
        for schema, channel, message, ros in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            schemas[channel.topic] = schema.name
            t = message.log_time
            if channel.topic == f"{fleet}/cmd":
                cmd[t] = (ros.twist.linear.x, ros.twist.linear.y, ros.twist.angular.z)
            elif channel.topic == f"{fleet}/odom":
                q = ros.pose.pose.orientation
                odom[t] = (ros.pose.pose.position.x, ros.pose.pose.position.y, 2 * math.atan2(q.z, q.w))
            elif channel.topic.endswith("/joint_states"):
                robot = channel.topic.split("/")[-2]
                nan_positions += sum(1 for p in ros.position if math.isnan(p))
                for i, name in enumerate(ros.name):
                    joints[(t, robot, name)] = (ros.position[i], ros.velocity[i])
            elif channel.topic.endswith("/robot_description"):
                # A URDF parser mprd did not write: yourdfpy (lxml), with its own validation.
                robot = channel.topic.split("/")[-2]
                with tempfile.NamedTemporaryFile("w", suffix=".urdf", delete=False) as u:
                    u.write(ros.data)
                try:
                    model = yourdfpy.URDF.load(u.name, build_scene_graph=True, load_meshes=False)
                    urdfs[robot] = {"valid": bool(model.validate()), "joints": list(model.actuated_joint_names),
                                    "links": len(model.robot.links)}
                except Exception as e:
                    urdfs[robot] = {"valid": False, "error": str(e)}
                os.unlink(u.name)
            elif channel.topic == "/tf_static":
                tf_static = [f"{x.header.frame_id}->{x.child_frame_id}" for x in ros.transforms]
            elif channel.topic == "/diagnostics":
                diagnostics["count"] += 1
                diagnostics["names"] = sorted({d.name for d in ros.status} | set(diagnostics["names"]))
                diagnostics["keys"] = sorted({kv.key for d in ros.status for kv in d.values} | set(diagnostics.get("keys", [])))
                diagnostics["levels"] = sorted({int.from_bytes(d.level, "little") if isinstance(d.level, bytes) else int(d.level)
                                                for d in ros.status} | set(diagnostics["levels"]))
                for d in ros.status:
                    level = int.from_bytes(d.level, "little") if isinstance(d.level, bytes) else int(d.level)
                    if level != 0 and len(diagnostics.setdefault("not_ok", [])) < 10:
                        diagnostics["not_ok"].append(f"{d.name}: {d.message}")
    extra = {"latched": latched, "nan_positions": nan_positions, "urdf": urdfs, "tf_static": tf_static, "diagnostics": diagnostics,
             "metadata": metadata, "attachments": attachments}
    if csv_path == "-":  # a live recording: no CSV to compare with
        print(json.dumps({"counts": counts, "schemas": schemas, "mismatches": [], **extra}))
        return
    rows = list(csv.DictReader(open(csv_path)))
    cycles = {}
    for r in rows:
        cycles.setdefault(int(r["k"]), r)
    # Every cycle of the CSV has one command and one odometry message; the values agree.
    mismatches = []
    cmd_values = sorted(cmd.items())
    odom_values = sorted(odom.items())
    csv_cycles = [cycles[k] for k in sorted(cycles)]
    for (t, c), (_, o), r in zip(cmd_values, odom_values, csv_cycles):
        want_c = (float(r["xi_x_mps"]), float(r["xi_y_mps"]), float(r["xi_theta_radps"]))
        want_o = (float(r["x_m"]), float(r["y_m"]), float(r["theta_rad"]))
        if any(abs(a - b) > 2e-6 for a, b in zip(c, want_c)):
            mismatches.append(f"cmd of cycle {r['k']}: {c} vs {want_c}")
        if any(abs(a - b) > 2e-6 for a, b in zip(o, want_o)):
            mismatches.append(f"odom of cycle {r['k']}: {o} vs {want_o}")
    # Every wheel row of the CSV: the steering joint's position is β actual, the drive joint's
    # velocity ω actual.
    by_time = sorted({t for (t, _, _) in joints})
    k_of_time = dict(zip(by_time, sorted(cycles)))
    checked = 0
    for (t, robot, name), (pos, vel) in joints.items():
        k = k_of_time.get(t)
        wheel = name.removeprefix("wheel").split("_")[0]
        match = [r for r in rows if int(r["k"]) == k and r["robot"] == robot and r["wheel"] == wheel] if checked < 400 else None
        if match is None:
            continue
        checked += 1
        if not match:
            mismatches.append(f"{robot} {name} at cycle {k}: not in the CSV")
        elif name.endswith("_steer") and abs(pos - float(match[0]["beta_actual_rad"])) > 2e-6:
            mismatches.append(f"{robot} {name} at cycle {k}: β {pos} vs {match[0]['beta_actual_rad']}")
        elif name.endswith("_drive") and abs(vel - float(match[0]["omega_actual_radps"])) > 2e-5:
            mismatches.append(f"{robot} {name} at cycle {k}: ω {vel} vs {match[0]['omega_actual_radps']}")
    print(json.dumps({
        **extra,
        "counts": counts,
        "schemas": schemas,
        "csv_cycles": len(cycles),
        "csv_wheel_rows": len(rows),
        "joint_values_checked": checked,
        "mismatches": mismatches[:20],
    }))


def check_mcap_own(path, csv_path):
    """A drive of robots on their own paths: every robot's frame moves on /tf
    (base_link -> ROBOT/base_link) where drive.csv says it was, one transform per record, and
    every robot has its own odometry stream."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    import math

    rows = list(csv.DictReader(open(csv_path)))
    robots = [c[: -len("_x_m")] for c in rows[0].keys() if c.endswith("_x_m") and not c.endswith("_plan_m")]
    moves = {r: [] for r in robots}
    base_moves = []
    counts = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, ros in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic != "/tf":
                continue
            for x in ros.transforms:
                # The formation's frame stands at the origin: a robot's frame is where it is.
                if x.header.frame_id == "odom" and x.child_frame_id == "base_link":
                    t = x.transform.translation
                    if abs(t.x) > 1e-9 or abs(t.y) > 1e-9 or abs(x.transform.rotation.z) > 1e-9:
                        base_moves.append((t.x, t.y))
                for r in robots:
                    if x.header.frame_id == "base_link" and x.child_frame_id == f"{r}/base_link":
                        q = x.transform.rotation
                        moves[r].append((x.transform.translation.x, x.transform.translation.y,
                                         2 * math.atan2(q.z, q.w)))
    mismatches = []
    for r in robots:
        if len(moves[r]) != len(rows):
            mismatches.append(f"{r}: {len(moves[r])} transforms for {len(rows)} records")
        for i, (m, row) in enumerate(zip(moves[r], rows)):
            want = (float(row[f"{r}_x_m"]), float(row[f"{r}_y_m"]), float(row[f"{r}_theta_rad"]))
            dtheta = (m[2] - want[2] + math.pi) % (2 * math.pi) - math.pi
            if abs(m[0] - want[0]) > 2e-5 or abs(m[1] - want[1]) > 2e-5 or abs(dtheta) > 2e-5:
                mismatches.append(f"{r} record {i}: {m} vs {want}")
                break
    if base_moves:
        mismatches.append(f"odom -> base_link moves ({len(base_moves)} transforms, e.g. {base_moves[0]}): robots shown off their poses")
    travelled = {r: math.hypot(moves[r][-1][0] - moves[r][0][0], moves[r][-1][1] - moves[r][0][1]) if moves[r] else 0.0
                 for r in robots}
    print(json.dumps({"robots": robots, "counts": counts, "travelled_m": travelled, "records": len(rows),
                      "mismatches": mismatches[:20]}))


# std_srvs/srv/Trigger's type hash in ROS 2 Jazzy (REP 2016, over its request, response and
# event messages), as rmw_zenoh puts it in a service's key expression.
TRIGGER_HASH = "RIHS01_eeff2cd6fa5ad9d27cdf4dec64818317839b62f212a91e6b5304b634b2062c5f"


def service(endpoint, name):
    import struct

    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    # The generated messages of std_srvs/srv/Trigger (an empty request gets its one dummy member).
    ts.register(get_types_from_msg("uint8 structure_needs_at_least_one_member", "std_srvs/msg/Trigger_Request"))
    ts.register(get_types_from_msg("bool success\nstring message", "std_srvs/msg/Trigger_Response"))
    Request = ts.types["std_srvs/msg/Trigger_Request"]
    request = ts.serialize_cdr(Request(structure_needs_at_least_one_member=0), "std_srvs/msg/Trigger_Request")
    key = f"0/{name}/std_srvs::srv::dds_::Trigger_/{TRIGGER_HASH}"
    gid = bytes(range(16))
    attachment = struct.pack("<qqB", 7, time.time_ns(), 16) + gid
    out = {"key": key, "replies": []}
    with session(endpoint) as s:
        time.sleep(0.3)
        for reply in s.get(key, payload=bytes(request), attachment=attachment, timeout=25.0):
            if reply.ok is None:
                out["replies"].append({"error": reply.err.payload.to_string()})
                continue
            r = ts.deserialize_cdr(reply.ok.payload.to_bytes(), "std_srvs/msg/Trigger_Response")
            att = reply.ok.attachment.to_bytes() if reply.ok.attachment is not None else b""
            seq = struct.unpack("<q", att[:8])[0] if len(att) == 33 else None
            out["replies"].append({"success": bool(r.success), "message": r.message, "sequence": seq,
                                   "gid_echoed": att[17:] == gid, "encoding": str(reply.ok.encoding)})
    print(json.dumps(out))


def rest(url):
    import urllib.request

    with urllib.request.urlopen(url, timeout=10) as r:
        body = r.read()
        print(json.dumps({"status": r.status, "content_type": r.headers.get("Content-Type"),
                          "body": json.loads(body)}))


def count(endpoint, key_expr, seconds):
    import signal
    import threading

    counts = {}
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())

    def on_sample(sample):
        k = str(sample.key_expr)
        counts[k] = counts.get(k, 0) + 1

    with session(endpoint) as s:
        sub = s.declare_subscriber(key_expr, on_sample)
        print("ready", flush=True)
        done.wait(seconds)
        sub.undeclare()
    print(json.dumps({"counts": counts}), flush=True)


def ros2(endpoint, seconds, vx, w):
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    Twist, Vector3 = ts.types["geometry_msgs/msg/Twist"], ts.types["geometry_msgs/msg/Vector3"]

    def key(topic, ros_type):
        pkg, _, name = ros_type.split("/")
        return f"0/{topic}/{pkg}::msg::dds_::{name}_/{ts.hash_rihs01(ros_type)}"

    out = {"tokens": [], "odom": [], "errors": [], "cmd_vel_key": key("cmd_vel", "geometry_msgs/msg/Twist")}
    with session(endpoint) as s:
        time.sleep(0.5)

        def on_odom(sample):
            try:
                m = ts.deserialize_cdr(sample.payload.to_bytes(), "nav_msgs/msg/Odometry")
                att = sample.attachment.to_bytes() if sample.attachment is not None else b""
                out["odom"].append({
                    "x": m.pose.pose.position.x, "y": m.pose.pose.position.y,
                    "qz": m.pose.pose.orientation.z, "qw": m.pose.pose.orientation.w,
                    "frame": m.header.frame_id, "child": m.child_frame_id,
                    "attachment_bytes": len(att),
                })
            except Exception as e:
                out["errors"].append(f"odom: {e}")

        sub = s.declare_subscriber(key("odom", "nav_msgs/msg/Odometry"), on_odom)
        pub = s.declare_publisher(out["cmd_vel_key"])
        twist = Twist(linear=Vector3(x=vx, y=0.0, z=0.0), angular=Vector3(x=0.0, y=0.0, z=w))
        payload = ts.serialize_cdr(twist, "geometry_msgs/msg/Twist")
        end = time.time() + seconds
        while time.time() < end:
            pub.put(bytes(payload))
            time.sleep(0.05)
        time.sleep(1.5)  # the formation brakes after the last input; odometry keeps coming
        sub.undeclare()
        # The ROS 2 graph once the fleet has driven (every robot's topics declared).
        for reply in s.liveliness().get("@ros2_lv/0/**", timeout=2.0):
            if reply.ok is not None:
                out["tokens"].append(str(reply.ok.key_expr))
    # rosbags' type hashes of every type the bridge publishes, to compare with its tokens.
    out["hashes"] = {}
    for t in ["geometry_msgs/msg/TwistStamped", "nav_msgs/msg/Odometry", "nav_msgs/msg/Path", "sensor_msgs/msg/JointState",
              "tf2_msgs/msg/TFMessage", "std_msgs/msg/String", "diagnostic_msgs/msg/DiagnosticArray",
              "visualization_msgs/msg/MarkerArray"]:
        pkg, _, name = t.split("/")
        out["hashes"][f"{pkg}::msg::dds_::{name}_"] = ts.hash_rihs01(t)
    last = out["odom"][-1] if out["odom"] else None
    out["odom_count"] = len(out["odom"])
    out["last_odom"] = last
    del out["odom"]
    print(json.dumps(out))


if __name__ == "__main__":
    cmd = sys.argv[1]
    if cmd == "inspect":
        inspect(sys.argv[2], sys.argv[3], sys.argv[4], float(sys.argv[5]))
    elif cmd == "mcap":
        check_mcap(sys.argv[2], sys.argv[3])
    elif cmd == "mcap-own":
        check_mcap_own(sys.argv[2], sys.argv[3])
    elif cmd == "ros2":
        ros2(sys.argv[2], float(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5]))
    elif cmd == "service":
        service(sys.argv[2], sys.argv[3])
    elif cmd == "rest":
        rest(sys.argv[2])
    elif cmd == "count":
        count(sys.argv[2], sys.argv[3], float(sys.argv[4]))
    else:
        sys.exit(f"unknown command {cmd}")
