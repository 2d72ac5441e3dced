#!/usr/bin/env node
// Serves the repository root on 127.0.0.1 so the page (www/), the package (js/, pkg/) and the
// weights (weights/) keep the same relative layout as in the npm package. "/" goes to the demo.
//   node scripts/serve.mjs [port]     (default 8080, or $PORT)
import { createServer } from 'node:http';
import { createReadStream, statSync } from 'node:fs';
import { extname, join, normalize, resolve, sep } from 'node:path';
import { fileURLToPath } from 'node:url';

const root = resolve(fileURLToPath(new URL('..', import.meta.url)));
const port = Number(process.argv[2] ?? process.env.PORT ?? 8080);
const types = {
  '.html': 'text/html; charset=utf-8', '.js': 'text/javascript; charset=utf-8',
  '.mjs': 'text/javascript; charset=utf-8', '.css': 'text/css; charset=utf-8',
  '.json': 'application/json', '.png': 'image/png', '.jpg': 'image/jpeg', '.webp': 'image/webp',
  '.wasm': 'application/wasm', '.tack': 'application/octet-stream', '.svg': 'image/svg+xml',
  '.ts': 'text/plain; charset=utf-8', '.txt': 'text/plain; charset=utf-8',
};

const server = createServer((req, res) => {
  const url = new URL(req.url, 'http://localhost');
  if (url.pathname === '/') {
    res.writeHead(302, { location: '/www/' });
    return res.end();
  }
  let path = normalize(join(root, decodeURIComponent(url.pathname)));
  if (path !== root && !path.startsWith(root + sep)) {
    res.writeHead(403);
    return res.end('forbidden');
  }
  let stat;
  try {
    stat = statSync(path);
    if (stat.isDirectory()) { path = join(path, 'index.html'); stat = statSync(path); }
  } catch {
    res.writeHead(404, { 'content-type': 'text/plain' });
    return res.end(`not found: ${url.pathname}`);
  }
  res.writeHead(200, {
    'content-type': types[extname(path)] ?? 'application/octet-stream',
    'content-length': stat.size,
    'cache-control': 'no-cache',
  });
  createReadStream(path).pipe(res);
});
server.listen(port, '127.0.0.1', () => {
  console.log(`tack demo: http://127.0.0.1:${port}/www/`);
});
