#!/usr/bin/env node
// Independent reader check of one MCAP file with Foxglove's own TypeScript libraries (@mcap/core, @mcap/nodejs).
//
//   node tests/js/check_mcap.mjs <file.mcap>
//
// Reads every record that a viewer would read, with every CRC the file carries checked, and prints one JSON
// object (a summary of what the JS reader saw) to stdout. On any error: a message on stderr and exit status 1
// (2 for a usage error). Checked, and by whom:
//   - summary CRC (footer): McapIndexedReader.Initialize, when the footer's CRC is non-zero;
//   - chunk CRCs (uncompressed data): McapIndexedReader.readMessages (validateCrcs defaults to true; passed
//     explicitly) and again by the linear McapStreamReader pass, when a chunk's CRC is non-zero;
//   - attachment CRCs: McapIndexedReader.readAttachments (validateCrcs, passed explicitly) and the stream pass;
//   - data section CRC (DataEnd record): NOT checked by either @mcap/core reader; this script computes it over
//     the bytes [0, DataEnd offset) with @foxglove/crc (the CRC library @mcap/core uses) and compares.
// Metadata, schema, channel and message-index records carry no CRC of their own in MCAP; they are covered
// only by the data section CRC above. The "crc" object of the output says which CRCs were present (non-zero).

import { readFileSync } from "node:fs";
import { open } from "node:fs/promises";
import { createRequire } from "node:module";

import { crc32Final, crc32Init, crc32Update } from "@foxglove/crc";
import zstd from "@foxglove/wasm-zstd";
import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { FileHandleReadable } from "@mcap/nodejs";

const JSON_ENCODING = "json";
const READ_BLOCK = 1 << 20;

class CheckError extends Error {}

function packageVersions() {
  const require = createRequire(import.meta.url);
  const versions = {};
  for (const name of ["@mcap/core", "@mcap/nodejs", "@foxglove/wasm-zstd", "@foxglove/crc"]) {
    // The package.json of each (not all of them export "./package.json", so locate it from the entry point).
    let dir = require.resolve(name);
    for (;;) {
      const parent = dir.slice(0, dir.lastIndexOf("/"));
      if (parent === dir || parent === "") {
        throw new CheckError(`cannot find package.json of ${name}`);
      }
      dir = parent;
      try {
        const pkg = JSON.parse(readFileSync(`${dir}/package.json`, "utf8"));
        if (pkg.name === name) {
          versions[name] = pkg.version;
          break;
        }
      } catch (err) {
        if (err.code !== "ENOENT") throw err;
      }
    }
  }
  return versions;
}

const decompressHandlers = {
  zstd: (buffer, decompressedSize) => {
    const size = Number(decompressedSize);
    const out = zstd.decompress(buffer, size);
    if (out.byteLength !== size) {
      // wasm-zstd returns however many bytes it produced; a short chunk must not pass silently.
      throw new CheckError(`zstd chunk decompressed to ${out.byteLength} bytes, expected ${size}`);
    }
    return out;
  },
};

function inc(map, key, by = 1) {
  map[key] = (map[key] ?? 0) + by;
}

function requiredOf(schema) {
  if (schema.encoding !== "jsonschema") return [];
  try {
    const parsed = JSON.parse(new TextDecoder("utf-8", { fatal: true }).decode(schema.data));
    return Array.isArray(parsed.required) ? parsed.required : [];
  } catch (err) {
    throw new CheckError(`jsonschema of schema ${schema.name} (id ${schema.id}) is not valid JSON: ${err.message}`);
  }
}

async function dataSectionCrc(readable, end) {
  let crc = crc32Init();
  for (let offset = 0n; offset < end; ) {
    const length = end - offset < BigInt(READ_BLOCK) ? end - offset : BigInt(READ_BLOCK);
    crc = crc32Update(crc, await readable.read(offset, length)); // consumed before the next read reuses the buffer
    offset += length;
  }
  return crc32Final(crc);
}

async function streamPass(handle, size) {
  // A second, linear read of the whole file, independent of the indexes.
  const reader = new McapStreamReader({ decompressHandlers, validateCrcs: true });
  const counts = {};
  const buffer = new Uint8Array(READ_BLOCK);
  let attachments = 0;
  let dataEnd;
  for (let position = 0; position < size; ) {
    const { bytesRead } = await handle.read(buffer, 0, Math.min(READ_BLOCK, size - position), position);
    if (bytesRead === 0) throw new CheckError(`unexpected end of file at ${position} in the stream pass`);
    position += bytesRead;
    reader.append(buffer.subarray(0, bytesRead)); // copied in
    for (let record; (record = reader.nextRecord()); ) {
      if (record.type === "Message") inc(counts, String(record.channelId));
      else if (record.type === "Attachment") attachments += 1;
      else if (record.type === "DataEnd") dataEnd = record;
    }
  }
  if (!reader.done()) throw new CheckError("stream pass: the file ends before the footer and magic");
  return { messages: counts, attachments, dataEndSeen: dataEnd !== undefined };
}

async function check(path) {
  const handle = await open(path, "r");
  try {
    await zstd.isLoaded;
    const readable = new FileHandleReadable(handle);
    const size = Number(await readable.size());
    const stage = (name, fn) =>
      fn().catch((err) => {
        err.message = `${name}: ${err.message}`;
        throw err;
      });

    const reader = await stage("opening the file (McapIndexedReader.Initialize)", () =>
      McapIndexedReader.Initialize({ readable, decompressHandlers }),
    );

    // Chunk CRC fields, straight from each chunk record's fixed-size head (opcode, length, start, end, size, crc).
    const chunks = [];
    for (const index of reader.chunkIndexes) {
      const head = await readable.read(index.chunkStartOffset, 37n);
      const view = new DataView(head.buffer, head.byteOffset, head.byteLength);
      chunks.push({
        offset: String(index.chunkStartOffset),
        compression: index.compression,
        compressedSize: String(index.compressedSize),
        uncompressedSize: String(index.uncompressedSize),
        uncompressedCrc: view.getUint32(33, true),
      });
    }

    const schemaOf = (channel) => reader.schemasById.get(channel.schemaId);
    const topics = {};
    const required = new Map();
    for (const channel of reader.channelsById.values()) {
      const schema = schemaOf(channel);
      if (channel.schemaId !== 0 && schema === undefined) {
        throw new CheckError(`channel ${channel.topic} refers to unknown schema id ${channel.schemaId}`);
      }
      if (topics[channel.topic] !== undefined) throw new CheckError(`two channels on topic ${channel.topic}`);
      topics[channel.topic] = {
        channelId: channel.id,
        count: 0,
        messageEncoding: channel.messageEncoding,
        schemaName: schema?.name ?? "",
        schemaEncoding: schema?.encoding ?? "",
        firstLogTime: null,
        lastLogTime: null,
      };
      if (channel.messageEncoding === JSON_ENCODING) required.set(channel.id, schema ? requiredOf(schema) : []);
    }

    const json = {};
    const decoder = new TextDecoder("utf-8", { fatal: true });
    let first;
    let last;
    let previous;
    let outOfOrder = 0;
    let total = 0;
    await stage("reading messages (McapIndexedReader.readMessages)", async () => {
      for await (const message of reader.readMessages({ validateCrcs: true })) {
        const channel = reader.channelsById.get(message.channelId);
        if (channel === undefined) throw new CheckError(`message on unknown channel id ${message.channelId}`);
        const topic = topics[channel.topic];
        const t = message.logTime;
        total += 1;
        topic.count += 1;
        if (topic.firstLogTime === null || t < BigInt(topic.firstLogTime)) topic.firstLogTime = String(t);
        if (topic.lastLogTime === null || t > BigInt(topic.lastLogTime)) topic.lastLogTime = String(t);
        if (first === undefined || t < first) first = t;
        if (last === undefined || t > last) last = t;
        if (previous !== undefined && t < previous) outOfOrder += 1;
        previous = t;
        if (channel.messageEncoding === JSON_ENCODING) {
          const entry = (json[channel.topic] ??= { parsed: 0, failures: 0, missingRequired: 0, firstFailure: null });
          let value;
          try {
            value = JSON.parse(decoder.decode(message.data));
          } catch (err) {
            entry.failures += 1;
            entry.firstFailure ??= `log time ${t}: ${err.message}`;
            continue;
          }
          entry.parsed += 1;
          const keys = value !== null && typeof value === "object" ? value : {};
          if (required.get(channel.id).some((key) => !(key in keys))) entry.missingRequired += 1;
        }
      }
    });

    const attachments = [];
    await stage("reading attachments (McapIndexedReader.readAttachments)", async () => {
      for await (const attachment of reader.readAttachments({ validateCrcs: true })) {
        attachments.push({
          name: attachment.name,
          mediaType: attachment.mediaType,
          dataLength: attachment.data.byteLength,
          logTime: String(attachment.logTime),
        });
      }
    });
    if (attachments.length !== reader.attachmentIndexes.length) {
      throw new CheckError(`read ${attachments.length} attachments, the index lists ${reader.attachmentIndexes.length}`);
    }
    const attachmentCrcs = [];
    for (const index of reader.attachmentIndexes) {
      const tail = await readable.read(index.offset + index.length - 4n, 4n); // the record's last field
      attachmentCrcs.push(new DataView(tail.buffer, tail.byteOffset, 4).getUint32(0, true));
    }

    const metadata = {};
    await stage("reading metadata (McapIndexedReader.readMetadata)", async () => {
      for await (const record of reader.readMetadata()) {
        if (metadata[record.name] !== undefined) throw new CheckError(`two metadata records named ${record.name}`);
        metadata[record.name] = [...record.metadata.keys()].sort();
      }
    });

    let dataSection = { present: reader.dataSectionCrc !== undefined, validated: false };
    if (reader.dataSectionCrc !== undefined) {
      const actual = await dataSectionCrc(readable, reader.dataEndOffset);
      if (actual !== reader.dataSectionCrc) {
        throw new CheckError(`Incorrect data section CRC ${actual} (expected ${reader.dataSectionCrc})`);
      }
      dataSection = { present: true, validated: true, value: actual };
    }

    const stream = await stage("stream pass (McapStreamReader)", () => streamPass(handle, size));
    const byId = Object.fromEntries(Object.entries(topics).map(([topic, t]) => [String(t.channelId), topic]));
    const streamCounts = Object.fromEntries(Object.entries(stream.messages).map(([id, n]) => [byId[id] ?? id, n]));
    for (const [topic, t] of Object.entries(topics)) {
      if ((streamCounts[topic] ?? 0) !== t.count) {
        throw new CheckError(
          `topic ${topic}: ${t.count} messages through the indexes, ${streamCounts[topic] ?? 0} in the chunks`,
        );
      }
    }

    if (stream.attachments !== reader.attachmentIndexes.length) {
      throw new CheckError(
        `${stream.attachments} attachments in the file, the index lists ${reader.attachmentIndexes.length}`,
      );
    }

    const stats = reader.statistics;
    return {
      file: path,
      bytes: size,
      profile: reader.header.profile,
      library: reader.header.library,
      reader: { packages: packageVersions(), node: process.version },
      messageCount: total,
      outOfOrder,
      topics,
      messageEncodings: [...new Set(Object.values(topics).map((t) => t.messageEncoding))].sort(),
      firstLogTime: first === undefined ? null : String(first),
      lastLogTime: last === undefined ? null : String(last),
      attachments,
      metadata,
      json,
      statistics:
        stats === undefined
          ? null
          : {
              messageCount: String(stats.messageCount),
              channelCount: stats.channelCount,
              schemaCount: stats.schemaCount,
              chunkCount: stats.chunkCount,
              attachmentCount: stats.attachmentCount,
              metadataCount: stats.metadataCount,
              messageStartTime: String(stats.messageStartTime),
              messageEndTime: String(stats.messageEndTime),
              channelMessageCounts: Object.fromEntries(
                [...stats.channelMessageCounts].map(([id, n]) => [byId[String(id)] ?? String(id), String(n)]),
              ),
            },
      chunks,
      stream: {
        messageCount: Object.values(stream.messages).reduce((a, b) => a + b, 0),
        topics: streamCounts,
        attachments: stream.attachments,
        dataEndSeen: stream.dataEndSeen,
      },
      crc: {
        summary: { present: reader.footer.summaryCrc !== 0, validated: reader.footer.summaryCrc !== 0 },
        chunks: {
          count: chunks.length,
          present: chunks.filter((c) => c.uncompressedCrc !== 0).length,
          validated: chunks.filter((c) => c.uncompressedCrc !== 0).length,
        },
        attachments: {
          count: attachmentCrcs.length,
          present: attachmentCrcs.filter((c) => c !== 0).length,
          validated: attachmentCrcs.filter((c) => c !== 0).length,
        },
        dataSection,
      },
    };
  } finally {
    await handle.close();
  }
}

const args = process.argv.slice(2);
if (args.length !== 1 || args[0].startsWith("-")) {
  process.stderr.write("usage: node check_mcap.mjs <file.mcap>\n");
  process.exit(2);
}
try {
  const result = await check(args[0]);
  process.stdout.write(`${JSON.stringify(result, null, 2)}\n`);
} catch (err) {
  process.stderr.write(`check_mcap: ${args[0]}: ${err?.message ?? err}\n`);
  process.exit(1);
}
