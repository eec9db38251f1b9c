// A headless live-view client built on Foxglove's own npm libraries, as Lichtblick and older
// Foxglove Studio are: FoxgloveClient (@foxglove/ws-protocol) over `ws`, offering only the
// protocol's published subprotocol, decoding ROS 2 CDR with @foxglove/rosmsg +
// @foxglove/rosmsg2-serialization from the schema each channel advertises, JSON as JSON.
//
// node foxglove_ws_client.js URL SECONDS TOPIC[=N][,TOPIC[=N]...]
// ends once every TOPIC has brought N (default 1) messages, or after SECONDS; prints one JSON
// line: {subprotocol, errors, channels: {topic: {schemaName, encoding, count, last}}}
"use strict";
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");
const { parse } = require("@foxglove/rosmsg");
const { MessageReader } = require("@foxglove/rosmsg2-serialization");

const [url, seconds, topicList] = process.argv.slice(2);
const enough = new Map(
  topicList.split(",").map((t) => [t.split("=")[0], Number(t.split("=")[1] || 1)]),
);
const wanted = new Set(enough.keys());
const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
const report = { subprotocol: null, errors: [], channels: {} };
const bySubscription = new Map();

function plain(_key, value) {
  if (typeof value === "bigint") return Number(value);
  if (ArrayBuffer.isView(value)) return Array.from(value);
  return value;
}

let finished = false;
function finish() {
  if (finished) return;
  finished = true;
  // exit once the (possibly large) line has been flushed to the pipe
  process.stdout.write(JSON.stringify(report, plain) + "\n", () => process.exit(0));
}

client.on("open", () => {
  report.subprotocol = ws.protocol;
});
client.on("error", (err) => report.errors.push(String(err && err.message ? err.message : err)));
client.on("close", () => finish());
client.on("advertise", (channels) => {
  for (const ch of channels) {
    if (!wanted.has(ch.topic) || report.channels[ch.topic]) continue;
    let decode;
    if (ch.encoding === "cdr") {
      const reader = new MessageReader(parse(ch.schema, { ros2: true }));
      decode = (data) => reader.readMessage(data);
    } else {
      decode = (data) => JSON.parse(new TextDecoder().decode(data));
    }
    report.channels[ch.topic] = {
      schemaName: ch.schemaName,
      encoding: ch.encoding,
      count: 0,
      last: null,
    };
    bySubscription.set(client.subscribe(ch.id), { topic: ch.topic, decode });
  }
});
client.on("message", ({ subscriptionId, data }) => {
  const sub = bySubscription.get(subscriptionId);
  if (!sub) return;
  const entry = report.channels[sub.topic];
  try {
    entry.last = sub.decode(new Uint8Array(data.buffer, data.byteOffset, data.byteLength));
    entry.count += 1;
    const have = (t) => (report.channels[t] ? report.channels[t].count : 0);
    if ([...wanted].every((t) => have(t) >= enough.get(t))) finish();
  } catch (err) {
    report.errors.push(`${sub.topic}: ${err.message}`);
  }
});
setTimeout(finish, Number(seconds) * 1000);
