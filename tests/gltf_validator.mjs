// Khronos glTF-Validator on one .glb: prints its report's issue counts and messages as JSON.
// Usage: node tests/gltf_validator.mjs FILE.glb (with gltf-validator installed by `make setup`).
import { readFileSync } from "node:fs";
import { createRequire } from "node:module";

const require = createRequire(process.env.GLTF_VALIDATOR_HOME ? process.env.GLTF_VALIDATOR_HOME + "/" : import.meta.url);
const validator = require("gltf-validator");
const report = await validator.validateBytes(new Uint8Array(readFileSync(process.argv[2])), { maxIssues: 100 });
console.log(JSON.stringify({ issues: report.issues, extensionsUsed: report.info?.extensionsUsed ?? [] }));
