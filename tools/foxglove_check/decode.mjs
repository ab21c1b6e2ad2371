// Decode every message of an MCAP recording as Foxglove does, and print them as JSON lines.
//
// Foxglove reads a ros2 MCAP with @mcap/core (records), @foxglove/rosmsg (the ros2msg schema
// text: the root type, then each dependency after a line of '=' and 'MSG: <type>') and
// @foxglove/rosmsg2-serialization (CDR). This script uses those published libraries, pinned in
// package-lock.json, so that a test can check that Foxglove can open a dualstage recording.
//
// Usage: node decode.mjs FILE.mcap [--summary]
// Output (stdout): one JSON object per message {topic, schema, log_time_ns, message}, or with
// --summary one object {topic: {schema, count}}; int64 values are printed as strings.
// Exit status: 0 when every message decoded, 1 on the first schema or message that does not
// (the reason on stderr), 2 on bad usage.

import { readFileSync } from 'node:fs';

import { McapStreamReader } from '@mcap/core';
import { parse } from '@foxglove/rosmsg';
import { MessageReader } from '@foxglove/rosmsg2-serialization';
import { decompress as zstdDecompress } from 'fzstd';
import lz4 from 'lz4js';

const args = process.argv.slice(2);
const summaryOnly = args.includes('--summary');
const files = args.filter((a) => !a.startsWith('--'));
if (files.length !== 1) {
  process.stderr.write('usage: node decode.mjs FILE.mcap [--summary]\n');
  process.exit(2);
}

const decompressHandlers = {
  zstd: (data, size) => zstdDecompress(data, new Uint8Array(Number(size))),
  lz4: (data, size) => {
    const out = new Uint8Array(Number(size));
    lz4.decompressFrame(data, out);
    return out;
  },
};

function plain(value) {
  // JSON-friendly copy: bigint -> string, typed arrays -> arrays
  if (typeof value === 'bigint') {
    return value.toString();
  }
  if (ArrayBuffer.isView(value)) {
    return Array.from(value, plain);
  }
  if (Array.isArray(value)) {
    return value.map(plain);
  }
  if (value !== null && typeof value === 'object') {
    return Object.fromEntries(Object.entries(value).map(([k, v]) => [k, plain(v)]));
  }
  return value;
}

function fail(message) {
  process.stderr.write(`foxglove_check: ${files[0]}: ${message}\n`);
  process.exit(1);
}

const reader = new McapStreamReader({ decompressHandlers, validateCrcs: true });
reader.append(new Uint8Array(readFileSync(files[0])));

const schemas = new Map();
const channels = new Map();
const readers = new Map();
const summary = {};
for (let record; (record = reader.nextRecord()) !== undefined; ) {
  if (record.type === 'Schema') {
    schemas.set(record.id, record);
  } else if (record.type === 'Channel') {
    channels.set(record.id, record);
  } else if (record.type === 'Message') {
    const channel = channels.get(record.channelId);
    if (channel === undefined) {
      fail(`message on unknown channel ${record.channelId}`);
    }
    let decoder = readers.get(channel.id);
    if (decoder === undefined) {
      const schema = schemas.get(channel.schemaId);
      if (schema === undefined || schema.encoding !== 'ros2msg') {
        fail(`${channel.topic}: no ros2msg schema`);
      }
      if (channel.messageEncoding !== 'cdr') {
        fail(`${channel.topic}: message encoding ${channel.messageEncoding}, not cdr`);
      }
      try {
        const text = new TextDecoder().decode(schema.data);
        decoder = { reader: new MessageReader(parse(text, { ros2: true })), name: schema.name };
      } catch (err) {
        fail(`${channel.topic}: schema ${schema.name} rejected: ${err.message}`);
      }
      readers.set(channel.id, decoder);
      summary[channel.topic] = { schema: schema.name, count: 0 };
    }
    let message;
    try {
      message = decoder.reader.readMessage(record.data);
    } catch (err) {
      fail(`${channel.topic}: message at log time ${record.logTime} not decoded: ${err.message}`);
    }
    summary[channel.topic].count += 1;
    if (!summaryOnly) {
      process.stdout.write(JSON.stringify({
        topic: channel.topic,
        schema: decoder.name,
        log_time_ns: record.logTime.toString(),
        message: plain(message),
      }) + '\n');
    }
  }
}
if (!reader.done()) {
  fail('file ends before the MCAP footer');
}
if (summaryOnly) {
  process.stdout.write(JSON.stringify(summary) + '\n');
}
