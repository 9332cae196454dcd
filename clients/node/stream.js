#!/usr/bin/env node
// A helpcue client in Node.js, built from the protos alone (docs/clients.md).
//
//   node stream.js --target 127.0.0.1:50051 --openface run.csv [--utterances asr.csv]
//                  [--bundle NAME] [--session-id ID]
//   node stream.js --target 10.0.0.1:50051,10.0.0.2:50051,10.0.0.3:50051 ...
//
// Several targets: each session id goes to one of them, always the same while it is up,
// chosen by rendezvous hashing of the id (grpc-js has no ring_hash policy outside xDS; the
// Python client lets gRPC's ring_hash choose), and to the next in its order when that one
// does not answer; every call carries the session id in a 'session-id' header, which a
// proxy in front (Envoy's ring hash, docs/deploy.md) can hash on too. A session without
// --session-id gets a random one.
//
// Reads an OpenFace CSV (gaze) and a start_s,end_s,text CSV (the robot's own speech
// recognition), merges them by originating time, streams them as one session as fast as
// the server takes them (QUEUE_POLICY_BACKPRESSURE, flow control by 'drain'), and prints
// every server message as one JSON line, as @grpc/proto-loader gives it with the options
// below. Rejected inputs are also reported on stderr. Exit status: 0 the session ended
// OK; 1 the call ended with an error status (printed: code name and details); 2 a usage
// or file problem.
'use strict';

const crypto = require('node:crypto');
const fs = require('node:fs');
const path = require('node:path');
const grpc = require('@grpc/grpc-js');
const protoLoader = require('@grpc/proto-loader');

// keepCase: the field names of the .proto (snake_case); without it proto-loader renames
//   them to camelCase and the server never sees a field written in snake_case.
// enums: String: enum values by name ('QUEUE_POLICY_BACKPRESSURE'), checked against the
//   .proto, in both directions.
// longs: Number: uint64 counts (estimates_sent, message_index) as numbers, not Long objects.
// defaults: true: fields at their zero value are present (time_s: 0, needs_help: false).
// oneofs: true: each message says which member of its oneof is set (kind: 'estimate').
const LOADER_OPTIONS = { keepCase: true, enums: String, longs: Number, defaults: true, oneofs: true };
const PROTO_ROOT = path.resolve(__dirname, '..', '..', 'protos');

function loadService() {
  const definition = protoLoader.loadSync('helpcue/v1/helpcue.proto', { ...LOADER_OPTIONS, includeDirs: [PROTO_ROOT] });
  const v1 = grpc.loadPackageDefinition(definition).helpcue.v1;
  return { NeedService: v1.NeedService, enums: definition };
}

// An enum name that the .proto does not have would be sent as 0 (the default) without a
// word: check every name we send.
function checkEnum(definition, type, name) {
  const values = definition[`helpcue.v1.${type}`].type.value.map((v) => v.name);
  if (!values.includes(name)) throw new Error(`${name} is not a ${type} (${values.join(', ')})`);
  return name;
}

function parseArgs(argv) {
  const args = { target: '127.0.0.1:50051', openface: null, utterances: null, bundle: '', sessionId: '' };
  const names = { '--target': 'target', '--openface': 'openface', '--utterances': 'utterances',
    '--bundle': 'bundle', '--session-id': 'sessionId' };
  for (let i = 0; i < argv.length; i += 2) {
    const key = names[argv[i]];
    if (key === undefined || argv[i + 1] === undefined) throw new Error(`unknown or incomplete option ${argv[i]}`);
    args[key] = argv[i + 1];
  }
  if (!args.openface) throw new Error('--openface CSV is required');
  return args;
}

// One CSV line, with double-quoted fields ("ok, I have it").
function csvFields(line) {
  const out = [];
  let field = '';
  let quoted = false;
  for (let i = 0; i < line.length; i += 1) {
    const c = line[i];
    if (quoted) {
      if (c === '"' && line[i + 1] === '"') { field += '"'; i += 1; } else if (c === '"') quoted = false;
      else field += c;
    } else if (c === '"') quoted = true;
    else if (c === ',') { out.push(field); field = ''; } else field += c;
  }
  out.push(field);
  return out;
}

function readCsv(file) {
  const lines = fs.readFileSync(file, 'utf8').replace(/^\ufeff/, '').split(/\r?\n/).filter((l) => l.trim());
  const header = csvFields(lines[0]).map((h) => h.trim());
  return lines.slice(1).map((line) => {
    const cells = csvFields(line).map((v) => v.trim());
    return Object.fromEntries(header.map((h, k) => [h, cells[k]]));
  });
}

function number(row, column, where) {
  const v = Number.parseFloat(row[column]);
  if (!Number.isFinite(v)) throw new Error(`${where}: column ${column}: not a number: ${row[column]}`);
  return v;
}

// The gaze angles of a row: OpenFace 2.x columns, or (1.x) from the two eyes' gaze vectors
// averaged, atan2(x, -z) and atan2(y, -z) as OpenFace 2.0 defines them.
function angles(row, where) {
  if (row.gaze_angle_x !== undefined) return [number(row, 'gaze_angle_x', where), number(row, 'gaze_angle_y', where)];
  const g = ['x', 'y', 'z'].map((c) => (number(row, `gaze_0_${c}`, where) + number(row, `gaze_1_${c}`, where)) / 2);
  return [Math.atan2(g[0], -g[2]), Math.atan2(g[1], -g[2])];
}

// OpenFace rows (one face) → gaze_sample messages (rows with success 0 carry no angles).
function openfaceGaze(file) {
  return readCsv(file).map((row, k) => {
    const where = `${file}:${k + 2}`;
    const success = row.success === undefined || row.success === '1' || row.success === '1.0';
    const pose = ['x', 'y', 'z'].map((c) => (success && row[`pose_R${c}`] !== undefined
      ? number(row, `pose_R${c}`, where) : 0));
    const [x, y] = success ? angles(row, where) : [0, 0];
    const sample = {
      capture_time_s: number(row, 'timestamp', where),
      gaze_angle_x_rad: x,
      gaze_angle_y_rad: y,
      pose_rx_rad: pose[0], pose_ry_rad: pose[1], pose_rz_rad: pose[2],
      success,
    };
    if (row.confidence !== undefined) sample.confidence = Math.min(1, Math.max(0, number(row, 'confidence', where)));
    return { gaze_sample: sample };
  });
}

function utterances(file) {
  return readCsv(file).map((row, k) => ({
    utterance: { start_s: number(row, 'start_s', `${file}:${k + 2}`), end_s: number(row, 'end_s', `${file}:${k + 2}`),
      text: row.text },
  }));
}

// When a message is due on the session clock: a gaze sample (or frame, audio chunk) at its
// capture time; an utterance at its end (it is only known once it has ended).
function dueTime(msg) {
  if (msg.gaze_sample) return msg.gaze_sample.capture_time_s;
  if (msg.utterance) return msg.utterance.end_s;
  return 0;
}

// Time-ordered streams merged by due time; ties keep the order of the streams.
function merge(...streams) {
  const heads = streams.map(() => 0);
  const out = [];
  for (;;) {
    let best = -1;
    for (let k = 0; k < streams.length; k += 1) {
      if (heads[k] < streams[k].length
          && (best < 0 || dueTime(streams[k][heads[k]]) < dueTime(streams[best][heads[best]]))) best = k;
    }
    if (best < 0) return out;
    out.push(streams[best][heads[best]]);
    heads[best] += 1;
  }
}

// The targets in the order a session id tries them: highest rendezvous weight first
// (sha256 of id and target), so every client puts an id on the same server, and removing
// a server moves only the ids that were on it.
function targetOrder(targets, sessionId) {
  const weight = (t) => crypto.createHash('sha256').update(`${sessionId}\0${t}`).digest().readBigUInt64BE(0);
  return [...targets].sort((a, b) => (weight(b) > weight(a) ? 1 : weight(b) < weight(a) ? -1 : 0));
}

// The first target whose channel connects within 5 s (the session goes there).
async function firstReady(NeedService, order) {
  for (const target of order) {
    const client = new NeedService(target, grpc.credentials.createInsecure());
    const ready = await new Promise((resolve) => {
      client.waitForReady(Date.now() + 5000, (err) => resolve(!err));
    });
    if (ready) return { client, target };
    client.close();
    process.stderr.write(`helpcue: ${target} does not answer; trying the next\n`);
  }
  throw new Error(`no server answered (${order.join(', ')})`);
}

async function main() {
  const args = parseArgs(process.argv.slice(2));
  const { NeedService, enums } = loadService();
  const inputs = merge(openfaceGaze(args.openface), args.utterances ? utterances(args.utterances) : []);
  const targets = args.target.split(',').map((t) => t.trim()).filter((t) => t);
  if (!args.sessionId && targets.length > 1) args.sessionId = crypto.randomBytes(8).toString('hex');
  const { client } = targets.length > 1
    ? await firstReady(NeedService, targetOrder(targets, args.sessionId))
    : { client: new NeedService(targets[0], grpc.credentials.createInsecure()) };
  const metadata = new grpc.Metadata();
  if (args.sessionId) metadata.set('session-id', args.sessionId);
  const call = client.Session(metadata);
  let done = false;
  const status = new Promise((resolve) => {
    call.on('status', (s) => { done = true; resolve(s); });
    call.on('error', () => { done = true; }); // the status event carries the code and details
  });
  call.on('data', (msg) => {
    process.stdout.write(`${JSON.stringify(msg)}\n`);
    if (msg.kind === 'input_rejected') {
      const r = msg.input_rejected;
      process.stderr.write(`rejected ${r.input_kind} #${r.message_index}: ${r.field}: ${r.message}\n`);
    }
  });
  const send = async (msg) => {
    if (!call.write(msg)) { // the server is not reading: wait until it is, or the call ends
      await new Promise((resolve) => { call.once('drain', resolve); status.then(resolve); });
    }
  };
  await send({ config: {
    session_id: args.sessionId, bundle_name: args.bundle,
    queue_policy: checkEnum(enums, 'QueuePolicy', 'QUEUE_POLICY_BACKPRESSURE'),
    outputs: ['OUTPUT_KIND_NEED_ESTIMATE', 'OUTPUT_KIND_TRANSCRIPT'].map((o) => checkEnum(enums, 'OutputKind', o)),
  } });
  for (const msg of inputs) {
    if (done) break;
    await send(msg);
  }
  if (!done) {
    await send({ end: {} });
    call.end();
  }
  const s = await status;
  if (s.code !== grpc.status.OK) {
    const name = Object.keys(grpc.status).find((k) => grpc.status[k] === s.code);
    process.stderr.write(`helpcue: ${name}: ${s.details}\n`);
    process.exitCode = 1;
  }
  client.close();
}

main().catch((err) => {
  process.stderr.write(`stream.js: error: ${err.message}\n`);
  process.exitCode = 2;
});
