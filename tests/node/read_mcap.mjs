// Foxglove's own MCAP reader on a recording: prints what it read as one JSON line
// ({channels: [{topic, messageEncoding, schemaName, schemaEncoding}], messages: {topic: n},
// parsed: n}), or exits 1 with the reader's error. Every JSON message must parse.
import { open } from "node:fs/promises";
import { McapIndexedReader } from "@mcap/core";
import { FileHandleReadable } from "@mcap/nodejs";
import { loadDecompressHandlers } from "@mcap/support";

const handle = await open(process.argv[2], "r");
try {
  const reader = await McapIndexedReader.Initialize({
    readable: new FileHandleReadable(handle),
    decompressHandlers: await loadDecompressHandlers(),
  });
  const channels = [...reader.channelsById.values()].map((channel) => {
    const schema = reader.schemasById.get(channel.schemaId);
    return {
      topic: channel.topic,
      messageEncoding: channel.messageEncoding,
      schemaName: schema?.name ?? "",
      schemaEncoding: schema?.encoding ?? "",
    };
  });
  const topicOf = new Map([...reader.channelsById].map(([id, c]) => [id, c.topic]));
  const messages = {};
  let parsed = 0;
  const text = new TextDecoder("utf-8", { fatal: true });
  for await (const message of reader.readMessages()) {
    const topic = topicOf.get(message.channelId);
    messages[topic] = (messages[topic] ?? 0) + 1;
    JSON.parse(text.decode(message.data)); // every channel of ours is JSON
    parsed += 1;
  }
  console.log(JSON.stringify({ channels, messages, parsed }));
} finally {
  await handle.close();
}
