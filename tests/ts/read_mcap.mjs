#!/usr/bin/env node
// Read MCAP files with Foxglove's own TypeScript reader (@mcap/core), as an
// independent check of what HOI Animator writes.
//
//   node tests/ts/read_mcap.mjs FILE.mcap [FILE.mcap ...]
//
// Each file is read twice: through its summary and indexes (McapIndexedReader:
// the summary CRC, every chunk's CRC and every attachment's CRC are checked,
// every message is read in log-time order), then as a stream of records
// (McapStreamReader with CRC validation), and the two must agree with each
// other and with the file's statistics record. Prints one JSON array with one
// object per file: library, profile, schema names, channels (topic, schema,
// message count), attachments, metadata and what was checked; a file that
// fails has "ok": false and "error". Exits 1 when any file fails.

import { open } from "node:fs/promises";
import { crc32 } from "node:zlib";

import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import zstd from "@foxglove/wasm-zstd";

const STREAM_PIECE = 1 << 20;

const decompressHandlers = {
  zstd: (buffer, decompressedSize) => zstd.decompress(buffer, Number(decompressedSize)),
};

// A random-access view of an open file, as McapIndexedReader wants it.
class FileReadable {
  constructor(handle, size) {
    this.handle = handle;
    this.bytes = size;
  }
  async size() {
    return BigInt(this.bytes);
  }
  async read(offset, length) {
    const buffer = new Uint8Array(Number(length));
    const { bytesRead } = await this.handle.read(buffer, 0, buffer.length, Number(offset));
    if (bytesRead !== buffer.length) {
      throw new Error(`short read: ${bytesRead} of ${buffer.length} bytes at ${offset}`);
    }
    return buffer;
  }
}

async function readIndexed(handle, size) {
  const reader = await McapIndexedReader.Initialize({
    readable: new FileReadable(handle, size),
    decompressHandlers,
  });
  const counts = new Map();
  let messages = 0;
  let lastLogTime = -1n;
  for await (const message of reader.readMessages({ validateCrcs: true })) {
    if (message.logTime < lastLogTime) {
      throw new Error(`messages out of log-time order at ${message.logTime}`);
    }
    lastLogTime = message.logTime;
    counts.set(message.channelId, (counts.get(message.channelId) ?? 0) + 1);
    messages += 1;
  }
  const attachments = [];
  for await (const attachment of reader.readAttachments({ validateCrcs: true })) {
    attachments.push({
      name: attachment.name,
      mediaType: attachment.mediaType,
      bytes: attachment.data.byteLength,
    });
  }
  const metadata = [];
  for await (const record of reader.readMetadata()) {
    metadata.push({ name: record.name, entries: Object.fromEntries(record.metadata) });
  }
  if (reader.statistics) {
    for (const [channelId, count] of reader.statistics.channelMessageCounts) {
      if (BigInt(counts.get(channelId) ?? 0) !== count) {
        throw new Error(
          `channel ${channelId}: statistics count ${count} messages, the index read ${counts.get(channelId) ?? 0}`,
        );
      }
    }
  }
  let dataSectionCrc = "not written";
  if (reader.dataSectionCrc !== undefined) {
    let crc = 0;
    for (let at = 0n; at < reader.dataEndOffset; at += BigInt(STREAM_PIECE)) {
      const end = at + BigInt(STREAM_PIECE) < reader.dataEndOffset ? at + BigInt(STREAM_PIECE) : reader.dataEndOffset;
      crc = crc32(await new FileReadable(handle, size).read(at, end - at), crc);
    }
    if (crc !== reader.dataSectionCrc) {
      throw new Error(`data section CRC ${crc}, expected ${reader.dataSectionCrc}`);
    }
    dataSectionCrc = "validated";
  }
  const channels = [...reader.channelsById.values()]
    .sort((a, b) => a.id - b.id)
    .map((channel) => ({
      id: channel.id,
      topic: channel.topic,
      schema: reader.schemasById.get(channel.schemaId)?.name ?? null,
      schemaEncoding: reader.schemasById.get(channel.schemaId)?.encoding ?? null,
      messageEncoding: channel.messageEncoding,
      messages: counts.get(channel.id) ?? 0,
    }));
  return {
    library: reader.header.library,
    profile: reader.header.profile,
    chunks: reader.chunkIndexes.length,
    messages,
    schemas: [...new Set([...reader.schemasById.values()].map((schema) => schema.name))].sort(),
    channels,
    attachments,
    metadata,
    checks: {
      summaryCrc: reader.footer.summaryCrc !== 0 ? "validated" : "not written",
      chunkCrcs: "validated",
      attachmentCrcs: "validated",
      dataSectionCrc,
    },
  };
}

async function readStreamed(handle, size) {
  const reader = new McapStreamReader({ validateCrcs: true, decompressHandlers });
  const counts = new Map();
  let footer = false;
  for (let at = 0; at < size; at += STREAM_PIECE) {
    const piece = new Uint8Array(Math.min(STREAM_PIECE, size - at));
    await handle.read(piece, 0, piece.length, at);
    reader.append(piece);
    for (let record; (record = reader.nextRecord()); ) {
      if (record.type === "Message") {
        counts.set(record.channelId, (counts.get(record.channelId) ?? 0) + 1);
      } else if (record.type === "Footer") {
        footer = true;
      }
    }
  }
  if (!footer || !reader.done()) {
    throw new Error("the stream of records ends before the footer");
  }
  return counts;
}

async function check(file) {
  let handle;
  try {
    handle = await open(file, "r");
    const { size } = await handle.stat();
    const result = await readIndexed(handle, size);
    const streamed = await readStreamed(handle, size);
    for (const channel of result.channels) {
      if ((streamed.get(channel.id) ?? 0) !== channel.messages) {
        throw new Error(
          `${channel.topic}: the indexed read found ${channel.messages} messages, the streamed read ${streamed.get(channel.id) ?? 0}`,
        );
      }
    }
    result.checks.streamedRead = "validated";
    return { file, ok: true, ...result };
  } catch (error) {
    return { file, ok: false, error: String(error?.message ?? error) };
  } finally {
    await handle?.close();
  }
}

async function main(files) {
  if (files.length === 0) {
    console.error("usage: node tests/ts/read_mcap.mjs FILE.mcap [FILE.mcap ...]");
    return 2;
  }
  await zstd.isLoaded;
  const results = [];
  for (const file of files) {
    results.push(await check(file));
  }
  console.log(JSON.stringify(results, null, 1));
  return results.every((result) => result.ok) ? 0 : 1;
}

process.exitCode = await main(process.argv.slice(2));
