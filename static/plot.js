// Height-over-time plot of each UAV (like the paper's delivery figure), drawn on a canvas.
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
    const padL = 34, padB = 20, padT = 8, padR = 8;
    let tMax = -Infinity, zMax = 0.5;
    for (const s of this.series.values()) for (const [t, z] of s.pts) { tMax = Math.max(tMax, t); zMax = Math.max(zMax, z); }
    if (!Number.isFinite(tMax)) tMax = 0;
    const tMin = tMax - this.windowS;
    zMax = Math.ceil(zMax * 2) / 2 + 0.25;
    const X = (t) => padL + (w - padL - padR) * (t - tMin) / this.windowS;
    const Y = (z) => h - padB - (h - padB - padT) * (z / zMax);
    g.strokeStyle = '#dde3e9'; g.fillStyle = '#6b7785'; g.font = '11px system-ui'; g.lineWidth = 1;
    for (let z = 0; z <= zMax; z += 0.5) {
      g.beginPath(); g.moveTo(padL, Y(z)); g.lineTo(w - padR, Y(z)); g.stroke();
      g.fillText(z.toFixed(1), 4, Y(z) + 4);
    }
    g.fillText('height (m) vs time, last ' + Math.round(this.windowS / 60) + ' min', padL + 4, h - 5);
    let legendX = w - padR - 4;
    for (const [uav, s] of [...this.series.entries()].reverse()) {
      g.strokeStyle = s.color; g.lineWidth = 2; g.beginPath();
      s.pts.forEach(([t, z], i) => (i ? g.lineTo(X(t), Y(z)) : g.moveTo(X(t), Y(z))));
      g.stroke();
      const tw = g.measureText(uav).width;
      legendX -= tw + 18;
      g.fillStyle = s.color; g.fillRect(legendX, padT + 2, 10, 10);
      g.fillStyle = '#1f2933'; g.fillText(uav, legendX + 13, padT + 11);
    }
  }
}
