// Altitude-over-time plot of each UAV (like the paper's delivery figure), drawn on a canvas.
// Axis ticks are chosen so at most about six labels fit each axis, whatever the range
// (a 55 m implausible estimate used to print 110 piled-up labels).
export function niceStep(range, maxTicks = 6) {
  const raw = Math.max(range, 1e-6) / maxTicks;
  const mag = 10 ** Math.floor(Math.log10(raw));
  for (const f of [1, 2, 2.5, 5, 10]) if (f * mag >= raw) return f * mag;
  return 10 * mag;
}
export class HeightPlot {
  constructor(canvas, windowS = 300) {
    this.canvas = canvas;
    this.windowS = windowS;
    this.series = new Map(); // uav id -> {color, pts: [[t, z]]}
    this.pending = false;
  }
  add(uav, color, t, z) {
    if (!Number.isFinite(t) || !Number.isFinite(z)) return;
    let s = this.series.get(uav);
    if (!s) { s = { color, pts: [] }; this.series.set(uav, s); }
    const last = s.pts[s.pts.length - 1];
    if (last && t - last[0] < 0.1) return;
    s.pts.push([t, z]);
    const cut = t - this.windowS;
    while (s.pts.length && s.pts[0][0] < cut) s.pts.shift();
    this.schedule();
  }
  clear() { this.series.clear(); this.schedule(); }
  schedule() {
    if (this.pending) return;
    this.pending = true;
    requestAnimationFrame(() => { this.pending = false; this.draw(); });
  }
  draw() {
    const c = this.canvas, dpr = window.devicePixelRatio || 1;
    const w = c.clientWidth || 400, h = c.clientHeight || 180;
    if (c.width !== Math.round(w * dpr)) { c.width = Math.round(w * dpr); c.height = Math.round(h * dpr); }
    const g = c.getContext('2d');
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, w, h);
    const padL = 46, padB = 30, padT = 18, padR = 8;
    let tMax = -Infinity, zMax = 0.5, zMin = 0;
    for (const s of this.series.values()) for (const [t, z] of s.pts) { tMax = Math.max(tMax, t); zMax = Math.max(zMax, z); zMin = Math.min(zMin, z); }
    if (!Number.isFinite(tMax)) tMax = Date.now() / 1000;
    const tMin = tMax - this.windowS;
    const zStep = niceStep(zMax - zMin, Math.max(2, Math.floor((h - padB - padT) / 28)));
    zMin = Math.floor(zMin / zStep) * zStep;
    zMax = Math.ceil(zMax / zStep) * zStep;
    const X = (t) => padL + (w - padL - padR) * (t - tMin) / this.windowS;
    const Y = (z) => h - padB - (h - padB - padT) * ((z - zMin) / (zMax - zMin));
    g.strokeStyle = '#dde3e9'; g.fillStyle = '#6b7785'; g.font = '11px system-ui'; g.lineWidth = 1;
    g.textAlign = 'right';
    for (let z = zMin; z <= zMax + 1e-9; z += zStep) {
      g.beginPath(); g.moveTo(padL, Y(z)); g.lineTo(w - padR, Y(z)); g.stroke();
      g.fillText(`${Number(z.toFixed(2))}`, padL - 4, Y(z) + 4);
    }
    g.textAlign = 'center';
    const tStep = niceStep(this.windowS / 60, Math.max(2, Math.floor((w - padL - padR) / 70))) * 60;
    for (let back = 0; back <= this.windowS + 1e-9; back += tStep) {
      const x = X(tMax - back);
      g.beginPath(); g.moveTo(x, h - padB); g.lineTo(x, h - padB + 4); g.stroke();
      g.fillText(back === 0 ? 'now' : `−${Number((back / 60).toFixed(1))}`, x, h - padB + 15);
    }
    g.textAlign = 'left';
    g.fillText('altitude (m)', 4, 11);
    g.textAlign = 'right';
    g.fillText('time (min ago)', w - padR, h - 2);
    g.textAlign = 'left';
    let legendX = w - padR - 4;
    for (const [uav, s] of [...this.series.entries()].reverse()) {
      g.strokeStyle = s.color; g.lineWidth = 2; g.beginPath();
      s.pts.forEach(([t, z], i) => (i ? g.lineTo(X(t), Y(z)) : g.moveTo(X(t), Y(z))));
      g.stroke();
      const tw = g.measureText(uav).width;
      legendX -= tw + 18;
      g.fillStyle = s.color; g.fillRect(legendX, 2, 10, 10);
      g.fillStyle = '#1f2933'; g.fillText(uav, legendX + 13, 11);
    }
  }
}
