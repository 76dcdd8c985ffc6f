// ajv (strict, draft-07), a validator the project did not write, on the wire contract.
//
//   node validate.mjs messages SCHEMA_DIR   stdin: one {"kind", "base64"} per line (the bytes
//       of a JSON message, or of a frame's header); stdout: one {"ok", "error"} per line.
//       The bytes are read as a receiver must: UTF-8, fatal on bad bytes, a byte-order mark
//       kept (so JSON.parse refuses it), then JSON.parse, then the kind's schema from
//       SCHEMA_DIR, references resolved by ajv itself.
//   node validate.mjs mcap FILE             every message of a recording against the JSON
//       Schema its channel carries (compiled by ajv from the file alone); stdout: one JSON
//       line {messages, invalid: [{topic, error}], schemas}; exit 1 on any invalid message.
import { readFileSync, readdirSync } from "node:fs";
import { open } from "node:fs/promises";
import { createInterface } from "node:readline";
import Ajv from "ajv";
import { McapIndexedReader } from "@mcap/core";
import { FileHandleReadable } from "@mcap/nodejs";
import { loadDecompressHandlers } from "@mcap/support";

const utf8 = new TextDecoder("utf-8", { fatal: true, ignoreBOM: true });
const describe = (errors) =>
  (errors ?? []).map((e) => `${e.instancePath || "$"} ${e.message}`).join("; ");

async function messages(directory) {
  const ajv = new Ajv({ strict: true });
  for (const name of readdirSync(directory).filter((n) => n.endsWith(".json"))) {
    ajv.addSchema(JSON.parse(readFileSync(`${directory}/${name}`, "utf8")));
  }
  for await (const line of createInterface({ input: process.stdin })) {
    const { kind, base64 } = JSON.parse(line);
    let verdict;
    try {
      const message = JSON.parse(utf8.decode(Buffer.from(base64, "base64")));
      const validate = ajv.getSchema(`cotransport:${kind}.json`);
      verdict = validate(message)
        ? { ok: true, error: "" }
        : { ok: false, error: describe(validate.errors) };
    } catch (error) {
      verdict = { ok: false, error: `not JSON: ${error.message}` };
    }
    process.stdout.write(`${JSON.stringify(verdict)}\n`);
  }
}

async function mcap(path) {
  const handle = await open(path, "r");
  try {
    const reader = await McapIndexedReader.Initialize({
      readable: new FileHandleReadable(handle),
      decompressHandlers: await loadDecompressHandlers(),
    });
    const ajv = new Ajv({ strict: true });
    const compiled = new Map();
    for (const [id, schema] of reader.schemasById) {
      if (schema.encoding === "jsonschema") {
        const document = JSON.parse(utf8.decode(schema.data));
        delete document.$id; // a channel's schema stands alone: no registry to clash in
        compiled.set(id, ajv.compile(document));
      }
    }
    const channels = new Map([...reader.channelsById].map(([id, c]) => [id, c]));
    let count = 0;
    const invalid = [];
    for await (const message of reader.readMessages()) {
      const channel = channels.get(message.channelId);
      const validate = compiled.get(channel.schemaId);
      count += 1;
      if (validate && !validate(JSON.parse(utf8.decode(message.data)))) {
        invalid.push({ topic: channel.topic, error: describe(validate.errors) });
      }
    }
    console.log(JSON.stringify({ messages: count, invalid, schemas: compiled.size }));
    process.exitCode = invalid.length ? 1 : 0;
  } finally {
    await handle.close();
  }
}

const [mode, target] = process.argv.slice(2);
if (mode === "messages") await messages(target);
else if (mode === "mcap") await mcap(target);
else {
  console.error("usage: node validate.mjs messages SCHEMA_DIR | mcap FILE");
  process.exitCode = 2;
}
