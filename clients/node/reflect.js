#!/usr/bin/env node
// List a server's services by gRPC reflection, and the file that defines a symbol.
//
//   node reflect.js --target 127.0.0.1:50051 [--version v1|v1alpha] [--symbol helpcue.v1.NeedService]
//
// Prints one JSON object: {"version", "services": [...], "file": {"name", "package"}}.
// The reflection protos are the ones @grpc/reflection ships (both versions).
'use strict';

const path = require('node:path');
const grpc = require('@grpc/grpc-js');
const protoLoader = require('@grpc/proto-loader');

const LOADER_OPTIONS = { keepCase: true, enums: String, longs: Number, defaults: true, oneofs: true };

function parseArgs(argv) {
  const args = { target: '127.0.0.1:50051', version: 'v1', symbol: '' };
  for (let i = 0; i < argv.length; i += 2) {
    const key = { '--target': 'target', '--version': 'version', '--symbol': 'symbol' }[argv[i]];
    if (key === undefined || argv[i + 1] === undefined) throw new Error(`unknown or incomplete option ${argv[i]}`);
    args[key] = argv[i + 1];
  }
  if (!['v1', 'v1alpha'].includes(args.version)) throw new Error(`--version: v1 or v1alpha, not ${args.version}`);
  return args;
}

// Fields 1 (name) and 2 (package) of a serialized FileDescriptorProto.
function fileNameAndPackage(bytes) {
  const out = {};
  let i = 0;
  const varint = () => {
    let v = 0;
    let shift = 0;
    for (;;) {
      const b = bytes[i];
      i += 1;
      v += (b & 0x7f) * 2 ** shift;
      shift += 7;
      if (b < 0x80) return v;
    }
  };
  while (i < bytes.length && (out.name === undefined || out.package === undefined)) {
    const tag = varint();
    if ((tag & 7) !== 2) break; // both are length-delimited and come first
    const len = varint();
    const text = Buffer.from(bytes.subarray(i, i + len)).toString('utf8');
    i += len;
    if (tag >> 3 === 1) out.name = text;
    else if (tag >> 3 === 2) out.package = text;
  }
  return out;
}

function ask(stub, request) {
  return new Promise((resolve, reject) => {
    const call = stub.ServerReflectionInfo();
    call.on('data', (response) => resolve(response));
    call.on('error', reject);
    call.write(request);
    call.end();
  });
}

async function main() {
  const args = parseArgs(process.argv.slice(2));
  const root = path.join(path.dirname(require.resolve('@grpc/reflection/package.json')), 'build', 'proto');
  const definition = protoLoader.loadSync(`grpc/reflection/${args.version}/reflection.proto`,
    { ...LOADER_OPTIONS, includeDirs: [root] });
  const pkg = grpc.loadPackageDefinition(definition).grpc.reflection[args.version];
  const stub = new pkg.ServerReflection(args.target, grpc.credentials.createInsecure());
  const listed = await ask(stub, { list_services: '' });
  const out = { version: args.version, services: listed.list_services_response.service.map((s) => s.name) };
  if (args.symbol) {
    const found = await ask(stub, { file_containing_symbol: args.symbol });
    if (found.message_response === 'error_response') throw new Error(found.error_response.error_message);
    out.file = fileNameAndPackage(found.file_descriptor_response.file_descriptor_proto[0]);
  }
  process.stdout.write(`${JSON.stringify(out)}\n`);
  stub.close();
}

main().catch((err) => {
  process.stderr.write(`reflect.js: ${err.code !== undefined ? `${grpc.status[err.code]}: ` : ''}${err.details || err.message}\n`);
  process.exitCode = 1;
});
