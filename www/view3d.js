// A small interactive 3D view on a 2D canvas: camera frusta, the rays of the cameras that made
// each point, and the triangulated points. Drag to orbit, wheel to zoom.

const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const add = (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
const scale = (a, s) => [a[0] * s, a[1] * s, a[2] * s];
const norm = (a) => Math.hypot(a[0], a[1], a[2]);

/** Camera centre and the world position of pixel (u, v) at depth `d`. */
function cameraGeometry(c) {
  const m = c.world_from_camera;
  const centre = [m[0][3], m[1][3], m[2][3]];
  const at = (u, v, d) => {
    const x = ((u - c.cx) / c.fx) * d;
    const y = ((v - c.cy) / c.fy) * d;
    return [0, 1, 2].map((r) => m[r][0] * x + m[r][1] * y + m[r][2] * d + m[r][3]);
  };
  return { centre, at };
}

export class View3d {
  constructor(canvas) {
    this.canvas = canvas;
    this.yaw = 0.6;
    this.pitch = 0.4;
    this.zoom = 1;
    this.state = null;
    let drag = null;
    canvas.addEventListener('pointerdown', (e) => { drag = [e.clientX, e.clientY]; canvas.setPointerCapture(e.pointerId); });
    canvas.addEventListener('pointerup', () => { drag = null; });
    canvas.addEventListener('pointermove', (e) => {
      if (!drag) return;
      this.yaw += (e.clientX - drag[0]) * 0.01;
      this.pitch = Math.max(-1.5, Math.min(1.5, this.pitch + (e.clientY - drag[1]) * 0.01));
      drag = [e.clientX, e.clientY];
      this.draw();
    });
    canvas.addEventListener('wheel', (e) => {
      e.preventDefault();
      this.zoom *= Math.exp(-e.deltaY * 0.001);
      this.draw();
    }, { passive: false });
  }

  update(state) {
    this.state = state;
    this.draw();
  }

  draw() {
    const { canvas } = this;
    const ctx = canvas.getContext('2d');
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    const s = this.state;
    const cams = s?.cameras?.cameras ?? [];
    if (!cams.length) {
      ctx.fillStyle = '#9aa3ad';
      ctx.font = '14px system-ui';
      ctx.fillText('Load a calibration (or a sample scene) to see the cameras and 3D points.', 12, 24);
      return;
    }
    const geo = cams.map(cameraGeometry);
    const points = s.keypoints.filter((k) => k.triangulation).map((k) => ({ p: k.triangulation.point, k }));
    const all = [...geo.map((g) => g.centre), ...points.map((q) => q.p)];
    const centre = scale(all.reduce(add, [0, 0, 0]), 1 / all.length);
    const radius = Math.max(1e-3, ...all.map((p) => norm(sub(p, centre))));
    const frustum = radius * 0.25;
    // Orbit camera: rotate the world by yaw about z and pitch about x, then look down −z.
    const [cy, sy, cp, sp] = [Math.cos(this.yaw), Math.sin(this.yaw), Math.cos(this.pitch), Math.sin(this.pitch)];
    const distance = (radius * 3) / this.zoom;
    const f = Math.min(canvas.width, canvas.height) * 0.9;
    const project = (p) => {
      const q = sub(p, centre);
      const x1 = cy * q[0] - sy * q[1];
      const y1 = sy * q[0] + cy * q[1];
      const y2 = cp * y1 - sp * q[2];
      const z2 = sp * y1 + cp * q[2];
      const depth = distance + y2;
      if (depth <= 1e-6) return null;
      return [canvas.width / 2 + (f * x1) / depth, canvas.height / 2 - (f * z2) / depth];
    };
    const line = (a, b, colour, width = 1, dash = []) => {
      const [pa, pb] = [project(a), project(b)];
      if (!pa || !pb) return;
      ctx.strokeStyle = colour;
      ctx.lineWidth = width;
      ctx.setLineDash(dash);
      ctx.beginPath();
      ctx.moveTo(...pa);
      ctx.lineTo(...pb);
      ctx.stroke();
      ctx.setLineDash([]);
    };
    const usedBy = (ci) => points.some((q) => q.k.triangulation.camerasUsed.includes(ci));
    cams.forEach((c, ci) => {
      const g = geo[ci];
      const corners = [[0, 0], [c.width, 0], [c.width, c.height], [0, c.height]].map(([u, v]) => g.at(u - 0.5, v - 0.5, frustum));
      const colour = usedBy(ci) ? '#4d8dff' : '#5a6270';
      const dash = usedBy(ci) || !points.length ? [] : [4, 3];
      for (let i = 0; i < 4; i++) {
        line(g.centre, corners[i], colour, 1.2, dash);
        line(corners[i], corners[(i + 1) % 4], colour, 1.2, dash);
      }
      const label = project(g.centre);
      if (label) {
        ctx.fillStyle = colour;
        ctx.font = '12px system-ui';
        ctx.fillText(c.name, label[0] + 4, label[1] - 4);
      }
    });
    for (const { p, k } of points) {
      for (const ci of k.triangulation.camerasUsed) {
        const c = geo[ci].centre;
        line(c, add(c, scale(sub(p, c), 1.15)), k.colour, 1, [2, 2]);
      }
      const q = project(p);
      if (q) {
        ctx.fillStyle = k.colour;
        ctx.strokeStyle = '#fff';
        ctx.beginPath();
        ctx.arc(q[0], q[1], 5, 0, 2 * Math.PI);
        ctx.fill();
        ctx.stroke();
      }
    }
  }
}
