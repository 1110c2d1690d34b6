// The Khronos glTF validator (npm gltf-validator) over one file: node gltf_validate.mjs NODE_MODULES FILE
// prints {errors, warnings, messages, info} as one JSON line (tests/gltf_tools.py installs the package).
import { readFileSync } from "node:fs";
import { createRequire } from "node:module";

const require = createRequire(process.argv[2] + "/");
const validator = require("gltf-validator");
const bytes = new Uint8Array(readFileSync(process.argv[3]));
const report = await validator.validateBytes(bytes, { maxIssues: 100 });
console.log(JSON.stringify({ errors: report.issues.numErrors, warnings: report.issues.numWarnings,
                             messages: report.issues.messages, info: report.info }));
