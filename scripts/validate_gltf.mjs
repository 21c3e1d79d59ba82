// Validate glTF 2.0 files with the Khronos glTF validator (npm gltf-validator).
// Usage: node scripts/validate_gltf.mjs FILE.glb [FILE.glb ...]
// Prints one JSON object per file (the validator's report: issues.numErrors, numWarnings,
// messages, info) on its own line; exits 1 if any file has an error.
import { readFile } from "node:fs/promises";
import path from "node:path";
import validator from "gltf-validator";

let failed = false;
for (const file of process.argv.slice(2)) {
  const data = await readFile(file);
  const report = await validator.validateBytes(new Uint8Array(data), {
    uri: path.basename(file),
    maxIssues: 200,
    externalResourceFunction: (uri) =>
      readFile(path.resolve(path.dirname(file), decodeURIComponent(uri))).then((b) => new Uint8Array(b)),
  });
  report.file = file;
  failed ||= report.issues.numErrors > 0;
  console.log(JSON.stringify(report));
}
process.exit(failed ? 1 : 0);
