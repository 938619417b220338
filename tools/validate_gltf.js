// Validates a .glb/.gltf with the Khronos glTF validator (npm package gltf-validator).
//
//   npm install --prefix ~/.cache/uvtrack-node gltf-validator
//   NODE_PATH=~/.cache/uvtrack-node/node_modules node tools/validate_gltf.js OUT.glb
//
// Prints the issue counts and messages as one line of JSON on stdout. Exit status: 0 no errors,
// 1 errors found, 2 usage or unreadable file, 77 the validator is not installed (the tests
// skip then). GLTF_VALIDATOR may name the package folder instead of NODE_PATH.
'use strict';
const fs = require('fs');

let validator;
try {
  validator = require(process.env.GLTF_VALIDATOR || 'gltf-validator');
} catch (e) {
  console.error('gltf-validator not found (npm install gltf-validator; set NODE_PATH or GLTF_VALIDATOR)');
  process.exit(77);
}
const file = process.argv[2];
if (!file) {
  console.error('usage: node tools/validate_gltf.js FILE.glb');
  process.exit(2);
}
let data;
try {
  data = fs.readFileSync(file);
} catch (e) {
  console.error(`${file}: ${e.message}`);
  process.exit(2);
}
validator
  .validateBytes(new Uint8Array(data), { uri: file, maxIssues: 100, writeTimestamp: false })
  .then((report) => {
    const i = report.issues;
    console.log(JSON.stringify({
      validator: report.validatorVersion,
      errors: i.numErrors,
      warnings: i.numWarnings,
      infos: i.numInfos,
      hints: i.numHints,
      messages: i.messages,
    }));
    process.exit(i.numErrors > 0 ? 1 : 0);
  }, (err) => {
    console.error(`${file}: ${err}`);
    process.exit(2);
  });
