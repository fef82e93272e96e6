// A Foxglove WebSocket client made of third-party code only: the official client of the
// protocol (@foxglove/ws-protocol) over the `ws` WebSocket of Node, both installed by
// scripts/install-peers.sh. Subscribes to the given topics and prints one JSON line per
// advertised channel it subscribes to and per message it receives (payload decoded from JSON).
// Exits 0 when the server closes the connection, 3 after the timeout.
//
// usage: node foxglove_client.cjs URL TOPIC[,TOPIC...] TIMEOUT_MS
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");

const [url, topicList, timeoutMs] = process.argv.slice(2);
const wanted = new Set(topicList.split(","));
// The `foxglove` crate's server speaks the protocol under the `foxglove.sdk.v1` subprotocol.
const client = new FoxgloveClient({ ws: new WebSocket(url, ["foxglove.sdk.v1"]) });
const bySubscription = new Map();
const decoder = new TextDecoder();
const print = (o) => process.stdout.write(JSON.stringify(o) + "\n");

client.on("advertise", (channels) => {
  for (const c of channels) {
    if (!wanted.has(c.topic)) continue;
    const id = client.subscribe(c.id);
    bySubscription.set(id, c);
    print({ advertise: c.topic, encoding: c.encoding, schemaName: c.schemaName,
      schemaEncoding: c.schemaEncoding, schema: c.schema });
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const c = bySubscription.get(subscriptionId);
  if (!c) return;
  print({ topic: c.topic, timestamp: timestamp.toString(), data: JSON.parse(decoder.decode(data)) });
});
client.on("error", (e) => process.stderr.write(`client error: ${e}\n`));
client.on("close", () => process.exit(0));
setTimeout(() => {
  process.stderr.write("timeout\n");
  process.exit(3);
}, Number(timeoutMs));
