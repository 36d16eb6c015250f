// An independent Foxglove WebSocket client (@foxglove/ws-protocol under node, `ws` as the socket):
// connects to URL, subscribes to every advertised channel, and prints one JSON line per event:
//   {"serverInfo": {...}}, {"advertise": [channel...]}, {"message": {"topic", "timestamp", "data"}}
// until SECONDS have passed or every topic in WANT has MIN messages. Used by tests/test_live.py.
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");

const [url, seconds, min, ...want] = process.argv.slice(2);
// foxglove-sdk servers speak "foxglove.sdk.v1" (the ws-protocol spec, renamed); older servers the original
const ws = new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
const topics = new Map();
const counts = new Map();
const decoder = new TextDecoder();
const out = (obj) => process.stdout.write(JSON.stringify(obj) + "\n");

function done() {
  return want.length > 0 && want.every((t) => (counts.get(t) || 0) >= Number(min));
}
let finished = false;
let timer = null;
function finish(code) {  // let node exit by itself: process.exit() can cut a piped stdout short
  if (finished) return;
  finished = true;
  out({ counts: Object.fromEntries(counts) });
  clearTimeout(timer);
  process.exitCode = code;
  client.close();
}
client.on("serverInfo", (info) => out({ serverInfo: info }));
client.on("advertise", (channels) => {
  out({ advertise: channels });
  for (const ch of channels) {
    const sub = client.subscribe(ch.id);
    topics.set(sub, ch.topic);
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const topic = topics.get(subscriptionId);
  const text = decoder.decode(new Uint8Array(data.buffer, data.byteOffset, data.byteLength));
  if (finished) return;
  out({ message: { topic, timestamp: timestamp.toString(), data: text } });
  counts.set(topic, (counts.get(topic) || 0) + 1);
  if (done()) finish(0);
});
client.on("error", (err) => { out({ error: String(err && err.message || err) }); });
timer = setTimeout(() => finish(done() ? 0 : 3), Number(seconds) * 1000);
process.on("SIGTERM", () => finish(done() ? 0 : 3));
