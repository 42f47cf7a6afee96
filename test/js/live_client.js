// A Foxglove WebSocket client (@foxglove/ws-protocol over ws) for test/test_live.py.
//
// Usage: node live_client.js URL TOPIC COUNT PARAMETER GOOD BAD
// Connects, subscribes to TOPIC, takes COUNT messages, unsubscribes, sets PARAMETER to GOOD
// then to BAD (a value the node refuses). Prints one JSON object per line: serverInfo,
// channel (the TOPIC's advertisement), message (base64 CDR payload), status, and
// parameterValues (with the request id "good" or "bad"); exits when both answers came.
'use strict';

const { FoxgloveClient } = require('@foxglove/ws-protocol');
const WebSocket = require('ws');

const [url, topic, countText, parameter, goodText, badText] = process.argv.slice(2);
const count = Number(countText);
// foxglove-sdk servers name the subprotocol foxglove.sdk.v1; its messages are those of
// foxglove.websocket.v1 (the library no longer checks the name).
const client = new FoxgloveClient({ ws: new WebSocket(url, ['foxglove.sdk.v1']) });
const print = (event, body) => process.stdout.write(JSON.stringify({ event, ...body }) + '\n');
let subscription = null;
let received = 0;
const answers = new Set();

client.on('error', (error) => {
  print('error', { message: String(error && error.message ? error.message : error) });
  process.exit(2);
});
client.on('serverInfo', (info) => print('serverInfo', { info }));
client.on('status', (status) => print('status', { level: status.level, message: status.message }));
client.on('advertise', (channels) => {
  for (const channel of channels) {
    if (channel.topic === topic && subscription === null) {
      print('channel', { channel });
      subscription = client.subscribe(channel.id);
    }
  }
});
client.on('message', ({ subscriptionId, data }) => {
  if (subscriptionId !== subscription || received >= count) {
    return;
  }
  received += 1;
  const bytes = Buffer.from(data.buffer, data.byteOffset, data.byteLength);
  print('message', { data: bytes.toString('base64') });
  if (received === count) {
    client.unsubscribe(subscription);
    client.setParameters([{ name: parameter, value: Number(goodText) }], 'good');
  }
});
client.on('parameterValues', ({ parameters, id }) => {
  print('parameterValues', { id, parameters });
  answers.add(id);
  if (id === 'good') {
    client.setParameters([{ name: parameter, value: Number(badText) }], 'bad');
  } else if (answers.has('good') && answers.has('bad')) {
    client.close();
    process.exit(0);
  }
});
