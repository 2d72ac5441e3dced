// The demo server (scripts/serve.mjs) against what a hostile or careless client sends: run as the
// real process on a free port, spoken to over raw sockets so that every request target reaches
// it byte for byte, as curl --path-as-is or a fuzzer would send it.
import { test, before, after } from 'node:test';
import assert from 'node:assert/strict';
import { spawn } from 'node:child_process';
import { connect } from 'node:net';
import { readFileSync } from 'node:fs';
import { fileURLToPath } from 'node:url';

const root = fileURLToPath(new URL('../..', import.meta.url));
let server;
let port;

before(async () => {
  server = spawn(process.execPath, ['scripts/serve.mjs', '0'], { cwd: root, stdio: ['ignore', 'pipe', 'inherit'] });
  port = await new Promise((resolve, reject) => {
    server.stdout.once('data', (line) => resolve(Number(/:(\d+)\//.exec(String(line))[1])));
    server.once('exit', (code) => reject(new Error(`server exited with ${code}`)));
  });
});

after(() => server?.kill());

/**
 * Sends one request with `target` written as it is (a string or raw bytes) and resolves to
 * `{status, headers, body}`; rejects if the server closes without an answer.
 */
function request(target, { method = 'GET', host = `127.0.0.1:${port}`, headers = {} } = {}) {
  const head = Buffer.concat([
    Buffer.from(`${method} `),
    Buffer.isBuffer(target) ? target : Buffer.from(target, 'latin1'),
    Buffer.from(` HTTP/1.1\r\nhost: ${host}\r\nconnection: close\r\n`),
    Buffer.from(Object.entries(headers).map(([k, v]) => `${k}: ${v}\r\n`).join('')),
    Buffer.from('\r\n'),
  ]);
  return new Promise((resolve, reject) => {
    const socket = connect(port, '127.0.0.1');
    const chunks = [];
    socket.on('data', (chunk) => chunks.push(chunk));
    socket.on('error', reject);
    socket.on('close', () => {
      const text = Buffer.concat(chunks).toString('latin1');
      const match = /^HTTP\/1\.1 (\d{3})[^\r\n]*\r\n([\s\S]*?)\r\n\r\n([\s\S]*)$/.exec(text);
      if (!match) return reject(new Error(`no HTTP answer to ${JSON.stringify(String(target))}: ${JSON.stringify(text)}`));
      const fields = Object.fromEntries(match[2].split('\r\n').map((line) => {
        const colon = line.indexOf(':');
        return [line.slice(0, colon).toLowerCase(), line.slice(colon + 1).trim()];
      }));
      resolve({ status: Number(match[1]), headers: fields, body: match[3] });
    });
    socket.write(head);
  });
}

test('serves the page, the package and the weights with their content types', async () => {
  const page = await request('/www/');
  assert.equal(page.status, 200);
  assert.match(page.headers['content-type'], /^text\/html/);
  assert.equal(page.body, readFileSync(`${root}/www/index.html`, 'latin1'));
  assert.match((await request('/www/app.js')).headers['content-type'], /^text\/javascript/);
  assert.match((await request('/js/index.js')).headers['content-type'], /^text\/javascript/);
  assert.match((await request('/js/index.d.ts')).headers['content-type'], /^text\/plain/);
  const weights = await request('/weights/tack.tack', { method: 'HEAD' });
  assert.equal(weights.status, 200);
  assert.equal(weights.headers['content-type'], 'application/octet-stream');
  assert.equal(Number(weights.headers['content-length']), readFileSync(`${root}/weights/tack.tack`).length);
  assert.equal(weights.body, '');
});

test('redirects / and folders without their slash to the page', async () => {
  const top = await request('/');
  assert.equal(top.status, 302);
  assert.equal(top.headers.location, '/www/');
  const folder = await request('/www');
  assert.equal(folder.status, 301);
  assert.equal(folder.headers.location, '/www/');
});

test('answers byte ranges and refuses unsatisfiable ones', async () => {
  const file = readFileSync(`${root}/www/app.js`, 'latin1');
  const part = await request('/www/app.js', { headers: { range: 'bytes=10-19' } });
  assert.equal(part.status, 206);
  assert.equal(part.body, file.slice(10, 20));
  const tail = await request('/www/app.js', { headers: { range: 'bytes=-5' } });
  assert.equal(tail.body, file.slice(-5));
  assert.equal((await request('/www/app.js', { headers: { range: `bytes=${file.length + 10}-` } })).status, 416);
  // Ranges that are not ranges (range-parser calls them unsatisfiable) end nothing but the request.
  for (const range of ['bytes=9-2', 'bytes=x-y', 'bytes=', 'lines=1-2', 'bytes=0-0,-1,5-']) {
    const { status } = await request('/www/app.js', { headers: { range } });
    assert.ok([200, 206, 416].includes(status), `${range}: ${status}`);
  }
});

test('malformed percent-encodings are 400', async () => {
  for (const target of ['/%', '/%E0%A4%A', '/%00', '/www/%', '/www/%E0%A4%A', '/www/%00', '/www/app.js%00.html']) {
    assert.equal((await request(target)).status, 400, target);
  }
});

test('.. traversal, raw and encoded, reaches nothing outside the folders', async () => {
  for (const target of ['/..', '/../Cargo.toml', '/www/../Cargo.toml', '/www/../../etc/passwd',
    '/www/%2e%2e/Cargo.toml', '/www/%2E%2E/%2e%2e/etc/passwd', '/www/..%2fCargo.toml',
    '/www/%2e%2e%2fCargo.toml', '/%2e%2e/Cargo.toml', '/www/..\\Cargo.toml', '/pkg/../.git/config']) {
    const { status } = await request(target);
    assert.ok([400, 403, 404].includes(status), `${target}: ${status}`);
  }
});

test('the rest of the clone is 404: .git, node_modules, sources, dotfiles', async () => {
  for (const target of ['/.git/config', '/.git/HEAD', '/node_modules/serve-static/package.json',
    '/Cargo.toml', '/src/lib.rs', '/scripts/serve.mjs', '/package.json', '/wwwx/', '/www2',
    '/www/.hidden', '/%77ww/index.html']) {
    assert.equal((await request(target)).status, 404, target);
  }
});

test('a foreign Host is refused, the loopback names are not', async () => {
  for (const host of ['evil.example', `evil.example:${port}`, `127.0.0.1:${port + 1}`, '127.0.0.1', `localhost.evil.example:${port}`, '']) {
    assert.equal((await request('/www/', { host })).status, 421, host);
  }
  for (const host of [`127.0.0.1:${port}`, `localhost:${port}`, `LOCALHOST:${port}`, `[::1]:${port}`]) {
    assert.equal((await request('/www/', { host })).status, 200, host);
  }
});

test('methods other than GET and HEAD are 405, and request targets not a path are 400', async () => {
  for (const method of ['POST', 'PUT', 'DELETE', 'OPTIONS', 'PATCH']) {
    const answer = await request('/www/', { method });
    assert.equal(answer.status, 405, method);
    assert.equal(answer.headers.allow, 'GET, HEAD');
  }
  assert.equal((await request(`http://127.0.0.1:${port}/www/`)).status, 400);
  assert.equal((await request('*', { method: 'GET' })).status, 400);
});

test('1 000 requests with random bytes in the path are all answered and the page still serves', async () => {
  // A seeded generator (mulberry32), so a failure names a path that reproduces.
  let seed = 26_029;
  const random = () => {
    seed = (seed + 0x6d2b79f5) | 0;
    let t = Math.imul(seed ^ (seed >>> 15), 1 | seed);
    t = (t + Math.imul(t ^ (t >>> 7), 61 | t)) ^ t;
    return ((t ^ (t >>> 14)) >>> 0) / 4294967296;
  };
  const statuses = new Map();
  for (let i = 0; i < 1000; i += 1) {
    const bytes = Buffer.from(Array.from({ length: 1 + Math.floor(random() * 40) }, () => Math.floor(random() * 256)));
    // Half start as a path into a served folder, so the bytes reach serve-static too.
    const target = Buffer.concat([Buffer.from(i % 2 ? '/www/' : '/'), bytes]);
    const { status } = await request(target);
    statuses.set(status, (statuses.get(status) ?? 0) + 1);
    assert.ok(status >= 200 && status < 500, `${target.toString('hex')}: ${status}`);
  }
  assert.ok(statuses.get(400) > 0, `some random paths are malformed: ${[...statuses]}`);
  assert.equal((await request('/www/')).status, 200);
  assert.equal(server.exitCode, null);
});
