// Reads an MCAP file as the Foxglove app does: @mcap/core's McapIndexedReader over
// @mcap/nodejs's FileHandleReadable, zstd chunks through @mcap/support, each channel's CDR
// decoded by @foxglove/rosmsg2-serialization from the ros2msg schema the file carries.
//
// node mcap_npm_reader.js FILE TOPIC[,TOPIC...]
// prints one JSON line: {topic: {schemaName, logTimes: ["ns", ...], messages: [...]}}; int64
// values are strings, a NaN is the string "NaN" (JSON has none)
"use strict";
const fs = require("node:fs/promises");
const { McapIndexedReader } = require("@mcap/core");
const { FileHandleReadable } = require("@mcap/nodejs");
const { loadDecompressHandlers } = require("@mcap/support");
const { parse } = require("@foxglove/rosmsg");
const { MessageReader } = require("@foxglove/rosmsg2-serialization");

function plain(_key, value) {
  if (typeof value === "bigint") return value.toString();
  if (ArrayBuffer.isView(value)) return Array.from(value);
  if (typeof value === "number" && Number.isNaN(value)) return "NaN";
  return value;
}

async function main() {
  const [file, topicList] = process.argv.slice(2);
  const wanted = new Set(topicList.split(","));
  const handle = await fs.open(file, "r");
  const reader = await McapIndexedReader.Initialize({
    readable: new FileHandleReadable(handle),
    decompressHandlers: await loadDecompressHandlers(),
  });
  const decoders = new Map();
  const out = {};
  for (const [id, channel] of reader.channelsById) {
    if (!wanted.has(channel.topic)) continue;
    const schema = reader.schemasById.get(channel.schemaId);
    const definition = parse(new TextDecoder().decode(schema.data), { ros2: true });
    decoders.set(id, new MessageReader(definition));
    out[channel.topic] = { schemaName: schema.name, logTimes: [], messages: [] };
  }
  for await (const msg of reader.readMessages({ topics: [...wanted] })) {
    const topic = reader.channelsById.get(msg.channelId).topic;
    out[topic].logTimes.push(msg.logTime);
    out[topic].messages.push(decoders.get(msg.channelId).readMessage(msg.data));
  }
  await handle.close();
  process.stdout.write(JSON.stringify(out, plain) + "\n");
}

main().catch((err) => {
  process.stderr.write(String(err && err.stack ? err.stack : err) + "\n");
  process.exit(1);
});
