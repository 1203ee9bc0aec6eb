#!/usr/bin/env node
// Independent check of a harvest MCAP recording with the TypeScript implementation (@mcap/core) and
// protobufjs: reads every message (CRC-validated), decodes each protobuf message with the schema embedded in
// the file, and prints a JSON summary that the Python tests compare with what was published.
//
//   node validate.mjs FILE.mcap            indexed reader (needs a complete file)
//   node validate.mjs FILE.mcap --stream   stream reader (works on truncated files: complete records only)
//
// Exit status: 0 valid, 1 a message failed to decode or the file is unreadable, 2 usage.
import { createHash } from "node:crypto";
import { open } from "node:fs/promises";

import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";

import { decompressHandlers } from "./decompress.mjs";

const READ_BLOCK = 1 << 20;

function sha256(bytes) {
  return createHash("sha256").update(bytes).digest("hex");
}

class Summary {
  constructor(path, reader) {
    this.path = path;
    this.reader = reader;
    this.complete = false;
    this.problem = "";
    this.messages = 0;
    this.decoded = 0;
    this.decodeFailures = [];
    this.channels = new Map(); // id -> {topic, schema, encoding, count, hashes, seqs}
    this.schemas = new Map(); // id -> {name, encoding, type}
    this.metadata = [];
  }

  addSchema(s) {
    if (this.schemas.has(s.id)) return;
    let type = null;
    if (s.encoding === "protobuf") {
      const fds = descriptor.FileDescriptorSet.decode(s.data);
      type = protobuf.Root.fromDescriptor(fds).lookupType(s.name);
    }
    this.schemas.set(s.id, { name: s.name, encoding: s.encoding, type });
  }

  addChannel(c) {
    if (this.channels.has(c.id)) return;
    const schema = this.schemas.get(c.schemaId);
    this.channels.set(c.id, {
      topic: c.topic, schema: schema ? schema.name : "", encoding: c.messageEncoding, count: 0, hashes: [], seqs: [],
    });
  }

  addMessage(m) {
    const ch = this.channels.get(m.channelId);
    if (!ch) throw new Error(`message on unknown channel ${m.channelId}`);
    ch.count += 1;
    ch.hashes.push(sha256(m.data));
    this.messages += 1;
    const schema = [...this.schemas.values()].find((s) => s.name === ch.schema);
    if (ch.encoding !== "protobuf" || !schema || !schema.type) return;
    try {
      const msg = schema.type.decode(m.data);
      this.decoded += 1;
      if (msg.header && msg.header.seq !== undefined) ch.seqs.push(Number(msg.header.seq));
    } catch (err) {
      if (this.decodeFailures.length < 10) this.decodeFailures.push(`${ch.topic}: ${err.message}`);
      else this.decodeFailures.push("...");
    }
  }

  toJSON() {
    const channels = {};
    for (const ch of this.channels.values()) {
      channels[ch.topic] = {
        schema: ch.schema, encoding: ch.encoding, messages: ch.count, seqs: ch.seqs,
        // order-independent digest of the payloads (readers may order equal log times differently)
        digest: sha256(Buffer.from([...ch.hashes].sort().join("\n"))),
      };
    }
    return {
      path: this.path, reader: this.reader, complete: this.complete, problem: this.problem,
      messages: this.messages, decoded: this.decoded, decode_failures: this.decodeFailures.length,
      failures: this.decodeFailures, channels, metadata: this.metadata,
    };
  }
}

async function indexed(path) {
  const fh = await open(path, "r");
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
    const out = new Summary(path, "indexed");
    for (const s of reader.schemasById.values()) out.addSchema(s);
    for (const c of reader.channelsById.values()) out.addChannel(c);
    for await (const m of reader.readMessages({ validateCrcs: true })) out.addMessage(m);
    for await (const md of reader.readMetadata()) out.metadata.push(md.name);
    out.complete = true;
    return out;
  } finally {
    await fh.close();
  }
}

async function stream(path) {
  const fh = await open(path, "r");
  const out = new Summary(path, "stream");
  const reader = new McapStreamReader({ decompressHandlers, validateCrcs: true });
  try {
    const buf = new Uint8Array(READ_BLOCK);
    for (;;) {
      const { bytesRead } = await fh.read(buf, 0, READ_BLOCK, null);
      if (bytesRead === 0) break;
      reader.append(buf.slice(0, bytesRead));
      for (let rec; (rec = reader.nextRecord()); ) {
        if (rec.type === "Schema") out.addSchema(rec);
        else if (rec.type === "Channel") out.addChannel(rec);
        else if (rec.type === "Message") out.addMessage(rec);
        else if (rec.type === "Metadata") out.metadata.push(rec.name);
      }
    }
    out.complete = reader.done();
    if (!out.complete) out.problem = `${reader.bytesRemaining()} bytes at the end form no complete record`;
    return out;
  } finally {
    await fh.close();
  }
}

async function main() {
  const args = process.argv.slice(2);
  const path = args.find((a) => !a.startsWith("--"));
  if (!path) {
    console.error("usage: validate.mjs FILE.mcap [--stream]");
    process.exit(2);
  }
  try {
    const summary = args.includes("--stream") ? await stream(path) : await indexed(path);
    console.log(JSON.stringify(summary));
    process.exit(summary.decodeFailures.length ? 1 : 0);
  } catch (err) {
    console.log(JSON.stringify({ path, error: String(err && err.message ? err.message : err) }));
    process.exit(1);
  }
}

main();
