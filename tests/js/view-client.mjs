// A Foxglove WebSocket client mprd did not write, for the live view test: Foxglove's own protocol
// client (@foxglove/ws-protocol) over `ws`, and Foxglove's ROS 2 CDR reader
// (@foxglove/rosmsg2-serialization) with the schemas as the server advertises them (parsed by
// @foxglove/rosmsg). It subscribes to every channel as it is advertised, decodes every message,
// prints "ready" once the first message decoded, and on SIGTERM/SIGINT (or after SECONDS)
// prints one JSON document: per topic the count, decode errors, messages with trailing bytes,
// the receive times (ns), and the decoded values the test compares with the fleet's data.
//
// Usage: node view-client.mjs ws://HOST:PORT [SECONDS]

// The packages are CommonJS: their exports come as the default export.
import wsProtocol from "@foxglove/ws-protocol";
import rosmsg from "@foxglove/rosmsg";
import rosmsg2 from "@foxglove/rosmsg2-serialization";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;
const { parse } = rosmsg;
const { MessageReader } = rosmsg2;

const [url, seconds] = process.argv.slice(2);
const client = new FoxgloveClient({ ws: new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]) });
const channels = new Map(); // channel id → { topic, schemaName, reader }
const bySubscription = new Map(); // subscription id → channel id
const topics = {}; // topic → what was received
let serverInfo = null;
let ready = false;
const statuses = [];

const time = (stamp) => stamp.sec * 1e6 + Math.round(stamp.nanosec / 1e3); // µs

function summarise(topic, schemaName, m) {
  const t = topics[topic];
  switch (schemaName) {
    case "geometry_msgs/msg/TwistStamped":
      t.values.push([time(m.header.stamp), m.twist.linear.x, m.twist.linear.y, m.twist.angular.z]);
      break;
    case "sensor_msgs/msg/JointState":
      t.names = m.name;
      t.nanPositions = (t.nanPositions ?? 0) + Array.from(m.position).filter((p) => Number.isNaN(p)).length;
      t.values.push([time(m.header.stamp), Array.from(m.position), Array.from(m.velocity)]);
      break;
    case "std_msgs/msg/String":
      t.values.push([m.data.length, m.data.slice(0, 200)]);
      break;
    case "visualization_msgs/msg/MarkerArray":
      t.values.push(m.markers.map((x) => [x.ns, x.id, x.action, x.header.frame_id, x.points.length]));
      break;
    case "diagnostic_msgs/msg/DiagnosticArray":
      t.values.push([time(m.header.stamp), m.status.map((d) => [d.name, d.level, d.message])]);
      break;
    case "nav_msgs/msg/Odometry":
      t.values.push([time(m.header.stamp), m.header.frame_id, m.child_frame_id, m.pose.pose.position.x, m.pose.pose.position.y]);
      break;
    case "nav_msgs/msg/Path":
      t.values.push([time(m.header.stamp), m.poses.length]);
      break;
    case "tf2_msgs/msg/TFMessage":
      t.frames = Array.from(new Set([...(t.frames ?? []), ...m.transforms.map((x) => `${x.header.frame_id}->${x.child_frame_id}`)]));
      break;
    default:
      break;
  }
}

client.on("serverInfo", (info) => {
  serverInfo = info;
});
client.on("status", (s) => statuses.push(s.message));
client.on("advertise", (advertised) => {
  for (const ch of advertised) {
    let reader = null;
    let error = null;
    try {
      reader = new MessageReader(parse(ch.schema, { ros2: true }));
    } catch (e) {
      error = String(e);
    }
    channels.set(ch.id, { topic: ch.topic, schemaName: ch.schemaName, reader });
    topics[ch.topic] = {
      schemaName: ch.schemaName,
      encoding: ch.encoding,
      schemaEncoding: ch.schemaEncoding,
      schemaError: error,
      count: 0,
      decodeErrors: 0,
      trailing: 0,
      receiveNs: [],
      values: [],
    };
    bySubscription.set(client.subscribe(ch.id), ch.id);
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const ch = channels.get(bySubscription.get(subscriptionId));
  if (!ch) return;
  const t = topics[ch.topic];
  t.count += 1;
  t.receiveNs.push(Number(timestamp));
  if (!ch.reader) return;
  try {
    const m = ch.reader.readMessage(data);
    if (ch.reader.lastReadHadTrailingBytes()) t.trailing += 1;
    summarise(ch.topic, ch.schemaName, m);
    if (!ready) {
      ready = true;
      console.log("ready");
    }
  } catch (e) {
    t.decodeErrors += 1;
    t.lastError = String(e);
  }
});
client.on("error", (e) => console.error(`client error: ${e}`));

let done = false;
function finish() {
  if (done) return;
  done = true;
  console.log(JSON.stringify({ serverInfo, statuses, topics }));
  client.close();
  process.exit(0);
}
process.on("SIGTERM", finish);
process.on("SIGINT", finish);
if (seconds) setTimeout(finish, Number(seconds) * 1000);
