// Khronos glTF validator over each file named on the command line: prints one JSON line per file
// ({file, errors, warnings, infos, messages}); exit status 1 if any file has an error.
import { readFile } from "node:fs/promises";
import validator from "gltf-validator";

let failed = false;
for (const file of process.argv.slice(2)) {
  const data = new Uint8Array(await readFile(file));
  const report = await validator.validateBytes(data, { maxIssues: 200, format: file.endsWith(".gltf") ? "gltf" : "glb" });
  const issues = report.issues;
  failed ||= issues.numErrors > 0;
  console.log(JSON.stringify({
    file, errors: issues.numErrors, warnings: issues.numWarnings, infos: issues.numInfos,
    codes: issues.messages.reduce((n, m) => ({ ...n, [m.code]: (n[m.code] ?? 0) + 1 }), {}),
    errorMessages: issues.messages.filter((m) => m.severity === 0).slice(0, 20)
      .map((m) => `${m.code} ${m.pointer ?? ""} ${m.message}`),
  }));
}
process.exit(failed ? 1 : 0);
