// Builds the dashboard into orchestrator/src/physeme/web/static/dist (served by
// `physeme serve` at /ui): bundles src/main.js with three.js into dashboard.js and copies
// index.html and style.css. Everything the page needs is in that folder; nothing is
// fetched from the internet when it runs.
//
//   node build.mjs           build (minified, with a source map)
//   node build.mjs --check   build into memory only: fails on any bundling error
import { build } from 'esbuild';
import { copyFileSync, mkdirSync } from 'node:fs';
import { dirname, join } from 'node:path';
import { fileURLToPath } from 'node:url';

const here = dirname(fileURLToPath(import.meta.url));
const out = join(here, '..', 'src', 'physeme', 'web', 'static', 'dist');
const check = process.argv.includes('--check');

const result = await build({
  entryPoints: [join(here, 'src', 'main.js')],
  bundle: true,
  format: 'esm',
  target: ['es2022'],
  minify: !check,
  sourcemap: !check,
  write: !check,
  outfile: join(out, 'dashboard.js'),
  logLevel: 'warning',
  metafile: true,
  legalComments: 'linked',
});
if (!check) {
  mkdirSync(out, { recursive: true });
  for (const name of ['index.html', 'style.css']) copyFileSync(join(here, 'src', name), join(out, name));
  const bytes = Object.values(result.metafile.outputs).reduce((sum, o) => sum + o.bytes, 0);
  console.log(`dashboard built into ${out} (${(bytes / 1024).toFixed(0)} KiB)`);
} else {
  console.log('dashboard bundles cleanly');
}
