// A viewer built on the official Foxglove client library (@foxglove/ws-protocol, over the `ws`
// package), as older Foxglove Studio and the JS tools on that library connect: it offers the
// subprotocol foxglove.websocket.v1 only.
//
// usage: NODE_PATH=<node_modules> node ws_protocol_client.cjs PORT TOPIC TIMEOUT_S
// Connects to ws://127.0.0.1:PORT, subscribes to TOPIC once advertised and prints one JSON line
// (the negotiated subprotocol, serverInfo, the advertised channels, the first message of TOPIC)
// when that message arrives (exit 0), on an error (exit 1) or after TIMEOUT_S (exit 2).
"use strict";
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");

const [port, topic, timeoutS] = process.argv.slice(2);
const ws = new WebSocket(`ws://127.0.0.1:${port}`, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
const out = { offered: FoxgloveClient.SUPPORTED_SUBPROTOCOL, channels: [] };
let subscription;

function done(code) {
  clearTimeout(timer);
  process.stdout.write(JSON.stringify(out) + "\n");
  try { client.close(); } catch (e) { /* closing anyway */ }
  process.exit(code);
}

const timer = setTimeout(() => { out.error = `no message of ${topic} within ${timeoutS} s`; done(2); },
                         Number(timeoutS) * 1000);
client.on("open", () => { out.subprotocol = ws.protocol; });
client.on("serverInfo", (info) => { out.serverInfo = { name: info.name, capabilities: info.capabilities }; });
client.on("advertise", (channels) => {
  for (const c of channels) {
    out.channels.push({ id: c.id, topic: c.topic, encoding: c.encoding, schemaName: c.schemaName });
    if (c.topic === topic && subscription === undefined) {
      subscription = client.subscribe(c.id);
    }
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  if (subscriptionId !== subscription) return;
  out.message = { topic, timestamp_ns: timestamp.toString(),
                  text: Buffer.from(data.buffer, data.byteOffset, data.byteLength).toString("utf8") };
  done(0);
});
client.on("error", (e) => { out.error = String((e && e.message) || e); done(1); });
client.on("close", (e) => { if (!out.message) { out.error = `closed (${e && e.code})`; done(1); } });
