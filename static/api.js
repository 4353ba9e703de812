// The REST/websocket paths the dashboard uses, in one place (they mirror the server's OpenAPI schema).
export const PATHS = {
  whoami: '/api/whoami',
  scenarios: '/api/scenarios',
  scenario: '/api/scenario',
  loadScenario: '/api/scenario/load',
  allocators: '/api/allocators',
  missions: '/api/missions',
  mission: (id) => `/api/missions/${encodeURIComponent(id)}`,
  missionAction: (id, action) => `/api/missions/${encodeURIComponent(id)}/${action}`,
  uavs: '/api/uavs',
  uavCommand: (id) => `/api/uavs/${encodeURIComponent(id)}/command`,
  landAll: '/api/uavs/land-all',
  history: '/api/missions/history',
  report: (id) => `/api/missions/${encodeURIComponent(id)}/report`,
  recording: (id) => `/api/missions/${encodeURIComponent(id)}/recording.mcap`,
  preflight: (id) => `/api/missions/${encodeURIComponent(id)}/preflight`,
  reassign: (id, task) => `/api/missions/${encodeURIComponent(id)}/tasks/${encodeURIComponent(task)}/reassign`,
  returnAll: '/api/uavs/return-all',
  alerts: '/api/alerts',
  ack: (seq) => `/api/alerts/${encodeURIComponent(seq)}/ack`,
  maps: '/api/maps',
  map: (id) => `/api/maps/${encodeURIComponent(id)}`,
  mapFile: (id, name) => `/api/maps/${encodeURIComponent(id)}/files/${encodeURIComponent(name)}`,
  mapPly: (id) => `/api/maps/${encodeURIComponent(id)}/map.ply`,
  sceneViews: '/ui/scene/views',
  sceneInspect: (view) => `/ui/scene/views/${encodeURIComponent(view)}/inspect`,
  sceneReplay: (view) => `/ui/scene/views/${encodeURIComponent(view)}/replay`,
  events: '/ws/events',
};

export class ApiError extends Error {
  constructor(status, detail) { super(detail); this.status = status; }
}

export class Api {
  constructor(token) { this.token = token; }
  async call(method, path, body) {
    const opts = { method, headers: { Authorization: `Bearer ${this.token}` } };
    if (body !== undefined) { opts.headers['Content-Type'] = 'application/json'; opts.body = JSON.stringify(body); }
    const r = await fetch(path, opts);
    const text = await r.text();
    let data = null;
    try { data = text ? JSON.parse(text) : null; } catch { data = text; }
    if (!r.ok) throw new ApiError(r.status, describe(data) || `${r.status} ${r.statusText}`);
    return data;
  }
  get(path) { return this.call('GET', path); }
  post(path, body = {}) { return this.call('POST', path, body); }
  async blob(path) {
    const r = await fetch(path, { headers: { Authorization: `Bearer ${this.token}` } });
    if (!r.ok) throw new ApiError(r.status, `${r.status} ${r.statusText}`);
    return r.blob();
  }
}

function describe(data) {
  if (!data) return '';
  if (typeof data === 'string') return data;
  const d = data.detail ?? data.error ?? data.message;
  if (typeof d === 'string') return d;
  if (Array.isArray(d)) return d.map((e) => (e.loc ? e.loc.join('.') + ': ' : '') + (e.msg || JSON.stringify(e))).join('; ');
  if (d && typeof d === 'object') return d.message || d.reason || JSON.stringify(d);
  return JSON.stringify(data);
}
