#!/usr/bin/env node
// Independent check of the Foxglove channels of a harvest recording: reads the file with @mcap/core (CRCs
// validated) and decodes every `foxglove.*` protobuf channel with the Foxglove schema package's OWN definitions
// (@foxglove/schemas: its message schemas turned into .proto by its generateProto, parsed by protobufjs), never
// with the schema embedded in the file. JSON channels are parsed as JSON. Prints a JSON summary per channel
// (what a 3D / image panel would read: frames, entities, primitives, image encodings).
//
//   node foxglove.mjs FILE.mcap
//
// Exit status: 0 every Foxglove message decoded, 1 a message failed or a schema is unknown, 2 usage.
import { open } from "node:fs/promises";
import { createRequire } from "node:module";

import { McapIndexedReader } from "@mcap/core";
import protobuf from "protobufjs";

import { decompressHandlers } from "./decompress.mjs";

const require = createRequire(import.meta.url);
const { foxgloveMessageSchemas, foxgloveEnumSchemas, generateProto } = require("@foxglove/schemas/internal");
const SCHEMAS_VERSION = require("@foxglove/schemas/package.json").version;

function foxgloveRoot() {
  const root = new protobuf.Root();
  for (const file of ["google/protobuf/timestamp.proto", "google/protobuf/duration.proto"]) {
    root.addJSON(protobuf.common[file].nested);
  }
  for (const schema of Object.values(foxgloveMessageSchemas)) {
    if (schema.protoEquivalent) continue; // Timestamp, Duration: the google.protobuf types above
    const enums = Object.values(foxgloveEnumSchemas).filter((e) => e.parentSchemaName === schema.name);
    protobuf.parse(generateProto(schema, enums), root, { keepCase: true });
  }
  root.resolveAll();
  return root;
}

const ns = (t) => (t ? Number(t.seconds ?? 0) * 1e9 + Number(t.nanos ?? 0) : 0);

class ChannelSummary {
  constructor(topic, schema, encoding) {
    Object.assign(this, { topic, schema, encoding, messages: 0, decoded: 0 });
    this.facts = {};
  }

  addSet(name, values) {
    const set = new Set(this.facts[name] ?? []);
    for (const v of values) set.add(v);
    this.facts[name] = [...set].sort();
  }

  max(name, value) {
    this.facts[name] = Math.max(this.facts[name] ?? -Infinity, value);
  }

  sum(name, value) {
    this.facts[name] = (this.facts[name] ?? 0) + value;
  }

  observe(msg) {
    switch (this.schema) {
      case "foxglove.FrameTransforms":
        this.addSet("children", msg.transforms.map((t) => t.child_frame_id));
        this.addSet("parents", msg.transforms.map((t) => t.parent_frame_id));
        this.max("stamped", Math.min(...msg.transforms.map((t) => ns(t.timestamp))));
        break;
      case "foxglove.SceneUpdate":
        this.addSet("entity_ids", msg.entities.map((e) => e.id));
        this.addSet("frame_ids", msg.entities.map((e) => e.frame_id));
        for (const kind of ["spheres", "cubes", "cylinders", "arrows", "texts"]) {
          this.max(kind, msg.entities.reduce((n, e) => n + (e[kind]?.length ?? 0), 0));
        }
        this.max("frame_locked", msg.entities.filter((e) => e.frame_locked).length);
        this.max("deletions", msg.deletions.length);
        break;
      case "foxglove.RawImage":
        this.addSet("encodings", [msg.encoding]);
        this.facts.size = [msg.width, msg.height, msg.step];
        this.facts.data_ok = msg.data.length === msg.step * msg.height;
        break;
      case "foxglove.CompressedImage":
        this.addSet("formats", [msg.format]);
        this.addSet("frame_ids", [msg.frame_id]);
        break;
      case "foxglove.CameraCalibration":
        this.facts.size = [msg.width, msg.height];
        break;
      case "foxglove.ImageAnnotations":
        this.max("points", msg.points.length);
        this.max("circles", msg.circles.length);
        this.max("fill_alpha", Math.max(0, ...msg.points.map((p) => p.fill_color?.a ?? 0)));
        break;
      default:
        break;
    }
  }
}

async function main() {
  const path = process.argv[2];
  if (!path) {
    console.error("usage: foxglove.mjs FILE.mcap");
    process.exit(2);
  }
  const root = foxgloveRoot();
  const fh = await open(path, "r");
  const failures = [];
  const channels = new Map();
  try {
    const { size } = await fh.stat();
    const readable = {
      size: async () => BigInt(size),
      read: async (offset, length) => {
        const buf = new Uint8Array(Number(length));
        await fh.read(buf, 0, Number(length), Number(offset));
        return buf;
      },
    };
    const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers });
    const types = new Map();
    for (const c of reader.channelsById.values()) {
      const schema = reader.schemasById.get(c.schemaId);
      const name = schema ? schema.name : "";
      if (!name.startsWith("foxglove.") && c.messageEncoding !== "json") continue;
      channels.set(c.id, new ChannelSummary(c.topic, name, c.messageEncoding));
      if (c.messageEncoding === "protobuf") {
        try {
          types.set(c.id, root.lookupType(name));
        } catch (err) {
          failures.push(`${c.topic}: @foxglove/schemas has no ${name}`);
        }
      }
    }
    for await (const m of reader.readMessages({ validateCrcs: true })) {
      const ch = channels.get(m.channelId);
      if (!ch) continue;
      ch.messages += 1;
      try {
        let msg;
        if (ch.encoding === "json") {
          msg = JSON.parse(new TextDecoder().decode(m.data));
          if (typeof msg.data === "string") ch.max("data_chars", msg.data.length);
        } else {
          const type = types.get(m.channelId);
          if (!type) continue;
          msg = type.toObject(type.decode(m.data), { longs: Number, defaults: true });
        }
        ch.decoded += 1;
        ch.observe(msg);
      } catch (err) {
        if (failures.length < 10) failures.push(`${ch.topic}: ${err.message}`);
      }
    }
  } finally {
    await fh.close();
  }
  const out = { path, schemas_package: `@foxglove/schemas@${SCHEMAS_VERSION}`, failures, channels: {} };
  for (const ch of channels.values()) {
    out.channels[ch.topic] = { schema: ch.schema, encoding: ch.encoding, messages: ch.messages, decoded: ch.decoded, ...ch.facts };
  }
  console.log(JSON.stringify(out, null, 1));
  process.exit(failures.length ? 1 : 0);
}

main().catch((err) => {
  console.log(JSON.stringify({ error: String(err && err.message ? err.message : err) }));
  process.exit(1);
});
