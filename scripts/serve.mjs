#!/usr/bin/env node
// Serves the demo on 127.0.0.1: the page (www/) and what it loads, in the npm package's layout
// (js/, pkg/, pkg-webgpu/, weights/), and nothing else of the clone. "/" goes to the page.
//   node scripts/serve.mjs [port]     (default 8080, or $PORT; 0 picks a free port)
// It prints the page's URL, with the port it got, once it listens.
//
// Each folder is served by serve-static (Express's), which answers HEAD and byte ranges, sets
// content types and ETags, and refuses `..`, NUL bytes, malformed percent-encodings and dotfiles.
// What is left here is what decides whether a request reaches it at all: the Host header (a
// page elsewhere that rebinds its DNS name to 127.0.0.1 sends its own name, so it cannot read
// what is served here), the method, and the first path segment. No request ends the process.
import { STATUS_CODES, createServer } from 'node:http';
import { join, resolve } from 'node:path';
import { fileURLToPath } from 'node:url';
import serveStatic from 'serve-static';

const root = resolve(fileURLToPath(new URL('..', import.meta.url)));
const port = Number(process.argv[2] ?? process.env.PORT ?? 8080);

/** What the page and the package load: every other path is 404. */
const FOLDERS = ['www', 'js', 'pkg', 'pkg-webgpu', 'weights'];
/** Names of this machine's loopback address that a local browser puts in `Host`. */
const LOOPBACK = ['127.0.0.1', 'localhost', '[::1]'];

const folders = new Map(FOLDERS.map((name) => [name, serveStatic(join(root, name), {
  dotfiles: 'ignore',
  fallthrough: false,
  setHeaders: (res, path) => {
    // mime-db calls .ts MPEG transport streams; here it is the package's TypeScript types.
    if (path.endsWith('.ts')) res.setHeader('content-type', 'text/plain; charset=utf-8');
  },
})]));

/** Ends `res` with `status` and its reason as plain text (or drops it if a body had begun). */
function fail(res, status, headers = {}) {
  if (res.headersSent) return res.destroy();
  res.writeHead(status, { 'content-type': 'text/plain; charset=utf-8', ...headers });
  res.end(`${status} ${STATUS_CODES[status] ?? ''}\n`);
}

/** Whether a request's `Host` header names the loopback address at the port listened on. */
function isLoopbackHost(host, listening) {
  return typeof host === 'string'
    && LOOPBACK.some((name) => host.toLowerCase() === `${name}:${listening}`);
}

/** The request target's path, if it is an origin-form path that decodes to text without NUL. */
function requestPath(url) {
  if (!url.startsWith('/')) return null;
  const raw = url.split(/[?#]/, 1)[0];
  try {
    return decodeURIComponent(raw).includes('\0') ? null : raw;
  } catch {
    return null;
  }
}

function handle(req, res) {
  if (!isLoopbackHost(req.headers.host, server.address().port)) return fail(res, 421);
  if (req.method !== 'GET' && req.method !== 'HEAD') return fail(res, 405, { allow: 'GET, HEAD' });
  const path = requestPath(req.url);
  if (path === null) return fail(res, 400);
  if (path === '/') {
    res.writeHead(302, { location: '/www/' });
    return res.end();
  }
  const folder = path.split('/')[1];
  const serve = folders.get(folder);
  if (!serve) return fail(res, 404);
  // serve-static sees the path inside its folder; redirects (`/www` → `/www/`) use the original.
  req.originalUrl = req.url;
  const inside = req.url.slice(1 + folder.length);
  req.url = inside.startsWith('/') ? inside : `/${inside}`;
  serve(req, res, (err) => fail(res, err?.statusCode ?? 500));
}

const server = createServer((req, res) => {
  try {
    handle(req, res);
  } catch (err) {
    console.error(`serve: ${req.method} ${JSON.stringify(req.url)}: ${err?.stack ?? err}`);
    fail(res, 500);
  }
});
server.listen(port, '127.0.0.1', () => {
  console.log(`tack demo: http://127.0.0.1:${server.address().port}/www/`);
});
