// Foxglove's reference client of the foxglove.websocket.v1 protocol (@foxglove/ws-protocol)
// on a live view: `node foxglove_v1_client.mjs ws://127.0.0.1:PORT`. It offers only the
// older subprotocol, as Lichtblick and Foxglove Studio do, subscribes to every channel it is
// told of, asks for the parameter /robot_description, and prints one JSON line per event:
// {event: "open", protocol}, {event: "serverInfo", info}, {event: "advertise", channels},
// {event: "message", subscription, topic, data} (the JSON message, parsed),
// {event: "parameterValues", parameters}, {event: "close", code}, {event: "error", message}.
// It runs until the server closes the connection or it receives SIGTERM.
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol; // a CommonJS module: no named exports

const ws = new WebSocket(process.argv[2], [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
const topicOf = new Map(); // subscription id -> topic
const text = new TextDecoder("utf-8", { fatal: true });
const emit = (event) => process.stdout.write(`${JSON.stringify(event)}\n`);

ws.on("open", () => emit({ event: "open", protocol: ws.protocol }));
client.on("error", (error) => emit({ event: "error", message: String(error?.message ?? error) }));
client.on("close", (event) => {
  emit({ event: "close", code: event?.code ?? null });
  process.exit(0);
});
client.on("serverInfo", (info) => {
  emit({ event: "serverInfo", info });
  if (info.capabilities.includes("parameters")) {
    client.getParameters(["/robot_description"], "urdf");
  }
});
client.on("advertise", (channels) => {
  emit({ event: "advertise", channels });
  for (const channel of channels) {
    topicOf.set(client.subscribe(channel.id), channel.topic);
  }
});
client.on("message", ({ subscriptionId, data }) => {
  const topic = topicOf.get(subscriptionId);
  const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  emit({ event: "message", subscription: subscriptionId, topic, data: JSON.parse(text.decode(bytes)) });
});
client.on("parameterValues", ({ parameters }) => emit({ event: "parameterValues", parameters }));
process.on("SIGTERM", () => {
  client.close();
  process.exit(0);
});
