// coopsar operator dashboard: missions, UAVs, live events, progress, embedded 3-D scene.
import { Api, PATHS } from './api.js';
import { HeightPlot } from './plot.js';

const PALETTE = ['#1f77b4', '#d62728', '#2ca02c', '#9467bd', '#ff7f0e', '#17becf', '#e377c2', '#8c564b'];
const $ = (sel) => document.querySelector(sel);
const el = (tag, attrs = {}, ...kids) => {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === 'class') e.className = v;
    else if (k === 'dataset') Object.assign(e.dataset, v);
    else if (k.startsWith('on')) e.addEventListener(k.slice(2), v);
    else if (v !== undefined && v !== null && v !== false) e.setAttribute(k, v === true ? '' : v);
  }
  for (const kid of kids.flat()) if (kid !== null && kid !== undefined) e.append(kid.nodeType ? kid : String(kid));
  return e;
};

const S = {
  api: null, role: null, ws: null, wsOpen: false,
  missions: new Map(), uavs: new Map(), uavOrder: [], focus: null,
  scenarios: [], allocators: [], events: [], view: null,
  lag: { events: [], telemetry: [] }, wsOpenedAt: 0,
  plot: null, startedAt: new Map(), endedAt: new Map(), lastEventSeq: 0, scenario: null,
};
window.coopsar = S; // for debugging from the console and for tests

// ---------------------------------------------------------------- login
function showLogin(message = '') {
  $('#app').hidden = true; $('#login').hidden = false;
  $('#login-error').textContent = message;
  $('#token').focus();
}

async function signIn(token) {
  const api = new Api(token);
  const me = await api.get(PATHS.whoami);
  S.api = api; S.role = me.role;
  sessionStorage.setItem('coopsar_token', token);
  document.body.classList.toggle('viewer', S.role !== 'operator');
  document.body.classList.toggle('operator', S.role === 'operator');
  $('#role').textContent = S.role;
  $('#login').hidden = true; $('#app').hidden = false;
  S.plot = new HeightPlot($('#height-plot'));
  await Promise.allSettled([loadCatalog(), refreshMissions(), refreshUavs()]);
  openScene();
  connectEvents();
}

$('#login-form').addEventListener('submit', async (ev) => {
  ev.preventDefault();
  try { await signIn($('#token').value.trim()); }
  catch (e) { showLogin(e.status === 401 || e.status === 403 ? 'That token was refused.' : `Cannot sign in: ${e.message}`); }
});
$('#logout').addEventListener('click', () => {
  sessionStorage.removeItem('coopsar_token');
  if (S.ws) S.ws.close();
  location.reload();
});

// ---------------------------------------------------------------- catalog / create
async function loadCatalog() {
  const [files, current, alloc] = await Promise.allSettled([
    S.api.get(PATHS.scenarios), S.api.get(PATHS.scenario), S.api.get(PATHS.allocators)]);
  S.scenarios = files.status === 'fulfilled' ? files.value : [];
  S.scenario = current.status === 'fulfilled' ? current.value.scenario : null;
  const names = alloc.status === 'fulfilled' ? alloc.value.names : [];
  const def = alloc.status === 'fulfilled' ? alloc.value.default : null;
  const sSel = $('#c-scenario');
  sSel.replaceChildren(...S.scenarios.map((f) => el('option', { value: f.name, selected: f.current }, f.name.replace(/\.json$/, ''))));
  const aSel = $('#c-allocator');
  aSel.replaceChildren(...names.map((n) => el('option', { value: n }, n + (n === def ? ' (default)' : ''))));
  if (def) aSel.value = def;
  const ms = S.scenario?.missions ?? [];
  $('#c-mission').replaceChildren(...ms.map((m) => el('option', { value: m.id }, `${m.id} (${m.type})`)));
  S.uavOrder = (S.scenario?.uavs ?? []).map((u) => u.id);
}
function normaliseList(v, key) { return Array.isArray(v) ? v : (v?.[key] ?? v?.items ?? []); }
async function switchScenario() {
  $('#mission-error').textContent = '';
  try { await S.api.post(PATHS.loadScenario, { name: $('#c-scenario').value }); }
  catch (e) { $('#mission-error').textContent = `Cannot switch scenario: ${e.message}`; }
  await loadCatalog();
}
$('#c-scenario').addEventListener('change', switchScenario);
$('#create-form').addEventListener('submit', async (ev) => {
  ev.preventDefault();
  $('#mission-error').textContent = '';
  try {
    const m = await S.api.post(PATHS.missions, { mission: $('#c-mission').value, allocator: $('#c-allocator').value });
    upsertMission(m.mission ?? m);
    S.focus = (m.mission ?? m).id;
    renderMissions();
  } catch (e) { $('#mission-error').textContent = `Create refused: ${e.message}`; }
});

// ---------------------------------------------------------------- missions
function upsertMission(m) {
  if (!m || !m.id) return;
  const old = S.missions.get(m.id) || {};
  S.missions.set(m.id, { ...old, ...m });
}
async function refreshMissions() {
  try {
    const list = normaliseList(await S.api.get(PATHS.missions), 'missions');
    for (const m of list) upsertMission(m);
    const ids = new Set(list.map((m) => m.id));
    for (const id of [...S.missions.keys()]) if (!ids.has(id)) S.missions.delete(id);
    renderMissions();
  } catch (e) { if (e.status === 401) showLogin('Session expired: sign in again.'); }
}
async function refreshMission(id) {
  try { upsertMission(await S.api.get(PATHS.mission(id))); renderMissions(); } catch { /* next poll retries */ }
}
function focusMission() {
  const all = [...S.missions.values()];
  if (S.focus && S.missions.has(S.focus)) return S.missions.get(S.focus);
  return all.find((m) => m.state === 'running' || m.state === 'paused') || all[all.length - 1] || null;
}
function actionsFor(m) {
  const st = m.state;
  const a = [];
  if (st === 'draft') a.push(['start', 'Start', 'primary']);
  if (st === 'running') a.push(['pause', 'Pause', '']);
  if (st === 'paused') a.push(['resume', 'Resume', 'primary']);
  if (st === 'draft' || st === 'running' || st === 'paused') a.push(['abort', 'Abort', 'danger']);
  return a;
}
let missionsSig = '';
function renderMissions() {
  const body = $('#missions tbody');
  const focus = focusMission();
  const sig = JSON.stringify([focus?.id, [...S.missions.values()].map((m) => [m.id, m.state, m.done, m.total])]);
  renderProgress();
  if (sig === missionsSig) return;
  missionsSig = sig;
  const rows = [...S.missions.values()].reverse().map((m) => {
    const done = m.done ?? (m.tasks || []).filter((t) => t.status === 'done').length;
    const total = m.total ?? (m.tasks || []).length;
    const cells = [];
    if (S.role === 'operator') {
      for (const [action, label, cls] of actionsFor(m)) {
        cells.push(el('button', { class: cls, type: 'button', dataset: { action, mission: m.id }, onclick: () => missionAction(m, action) }, label));
      }
    }
    if (m.state === 'completed' || m.state === 'aborted') {
      cells.push(el('button', { type: 'button', dataset: { action: 'inspect', mission: m.id }, onclick: () => inspectMap(m.id) }, 'Open map'));
      cells.push(el('button', { type: 'button', dataset: { action: 'ply', mission: m.id }, onclick: () => downloadPly(m.id) }, 'PLY'));
    }
    return el('tr', { class: focus && focus.id === m.id ? 'current' : '', dataset: { mission: m.id }, onclick: (ev) => { if (ev.target.tagName !== 'BUTTON') { S.focus = m.id; renderMissions(); } } },
      el('td', {}, m.name ?? m.id, el('div', { class: 'muted small' }, `${m.kind ?? ''} · ${m.allocator ?? ''}`)),
      el('td', {}, el('span', { class: `state ${m.state}` }, m.state)),
      el('td', {}, `${done}/${total}`),
      el('td', { class: 'actions-cell' }, cells));
  });
  body.replaceChildren(...rows);
}
async function missionAction(m, action) {
  $('#mission-error').textContent = '';
  if (action === 'abort') {
    const ok = await confirmDialog('Abort mission?', `Abort ${m.name ?? m.id}? Every UAV is sent home and the mission cannot be resumed.`, 'Abort mission');
    if (!ok) return;
  }
  try {
    const r = await S.api.post(PATHS.missionAction(m.id, action));
    upsertMission(r?.mission ?? r ?? {});
    S.focus = m.id;
    await refreshMission(m.id);
  } catch (e) { $('#mission-error').textContent = `${action} refused: ${e.message}`; }
}

function fmtDuration(s) {
  s = Math.max(0, Math.floor(s));
  const h = Math.floor(s / 3600), mm = Math.floor((s % 3600) / 60), ss = s % 60;
  return (h ? `${h}:${String(mm).padStart(2, '0')}` : `${mm}`) + `:${String(ss).padStart(2, '0')}`;
}
function renderProgress() {
  const m = focusMission();
  if (!m) { $('#p-mission').textContent = ''; return; }
  const done = m.done ?? 0, total = m.total ?? 0;
  $('#p-mission').textContent = `${m.name ?? m.id} (${m.state})`;
  $('#p-done').textContent = done; $('#p-total').textContent = total;
  $('#p-bar').style.width = total ? `${(100 * done) / total}%` : '0';
  const start = S.startedAt.get(m.id);
  const end = S.endedAt.get(m.id) ?? Date.now() / 1000;
  $('#p-elapsed').textContent = start ? fmtDuration((end ?? Date.now() / 1000) - start) : '0:00';
}

// ---------------------------------------------------------------- UAVs
function uavColor(id) {
  if (!S.uavOrder.includes(id)) S.uavOrder.push(id);
  return PALETTE[S.uavOrder.indexOf(id) % PALETTE.length];
}
function upsertUav(u) {
  const id = u.id ?? u.uav_id;
  if (!id) return;
  const merged = { ...(S.uavs.get(id) || { id }) };
  const tel = u.telemetry ?? (u.position ? u : null);
  if ('connected' in u) merged.connected = u.connected;
  if (u.mission) merged.missionState = u.mission;
  if (tel && tel.position) {
    const changed = !merged.position || tel.position.some((v, i) => v !== merged.position[i]);
    Object.assign(merged, {
      position: tel.position, battery: tel.battery, mode: tel.mode, landed: tel.landed,
      armed: tel.armed ?? merged.armed, node: tel.node ?? merged.node,
    });
    const age = u.telemetry_age_s;
    if (age !== undefined && age !== null) merged.lastSeen = Date.now() / 1000 - age;
    else if (changed && merged.lastSeen) merged.lastSeen = Math.max(merged.lastSeen, Date.now() / 1000 - 0.2);
    S.plot?.add(id, uavColor(id), Date.now() / 1000, tel.position[2]);
  }
  S.uavs.set(id, merged);
}
async function refreshUavs() {
  try {
    const list = normaliseList(await S.api.get(PATHS.uavs), 'uavs');
    for (const u of list) upsertUav(u);
    renderUavs();
  } catch (e) { if (e.status === 401) showLogin('Session expired: sign in again.'); }
}
function linkStatus(u) {
  const age = u.lastSeen ? Date.now() / 1000 - u.lastSeen : (u.age_s ?? Infinity);
  const connected = u.connected ?? Number.isFinite(age);
  if (!connected || !Number.isFinite(age)) return ['lost', 'no link', age];
  if (age > 3) return ['lost', `lost (${age.toFixed(1)} s)`, age];
  if (age > 1) return ['stale', `stale (${age.toFixed(1)} s)`, age];
  return ['ok', `ok (${age.toFixed(1)} s)`, age];
}
function uavCard(u) {
  const field = (name) => el('dd', { dataset: { field: name } }, '—');
  const cmds = S.role === 'operator'
    ? el('div', { class: 'cmds' },
      [['hold', 'Hold'], ['land', 'Land'], ['return_home', 'Return home']].map(([c, l]) =>
        el('button', { type: 'button', dataset: { command: c, uav: u.id }, onclick: () => uavCommand(u.id, c) }, l)))
    : null;
  return el('div', { class: 'uav', style: `--uav:${uavColor(u.id)}`, dataset: { uav: u.id } },
    el('h3', {}, u.id, el('span', { class: 'small', dataset: { field: 'link' } }, '')),
    el('dl', {},
      el('dt', {}, 'state'), field('state'),
      el('dt', {}, 'battery'), el('dd', { dataset: { field: 'battery' } }, el('span', { class: 'battery' }, el('i', {})), el('span', {}, '')),
      el('dt', {}, 'position'), field('position'),
      el('dt', {}, 'task'), field('task'),
      el('dt', {}, 'path'), field('path')),
    cmds);
}
function renderUavs() {
  const box = $('#uavs');
  for (const u of S.uavs.values()) {
    let card = box.querySelector(`.uav[data-uav="${CSS.escape(u.id)}"]`);
    if (!card) { card = uavCard(u); box.append(card); }
    const set = (name, text) => { const n = card.querySelector(`[data-field="${name}"]`); if (n.textContent !== text) n.textContent = text; };
    const [cls, text] = linkStatus(u);
    const link = card.querySelector('[data-field="link"]'); link.textContent = text; link.className = `link-${cls} small`;
    set('state', [u.mode, u.missionState?.phase, u.landed ? 'landed' : (u.armed ? 'flying' : null),
      u.missionState && !u.missionState.active ? `dropped: ${u.missionState.drop_reason}` : null].filter(Boolean).join(' · ') || '—');
    set('position', u.position ? u.position.map((v) => Number(v).toFixed(2)).join(', ') : '—');
    // the method that chose the task (planner stage, baseline or override): issue 22
    const method = u.method !== undefined ? u.method : u.missionState?.method;
    set('task', u.task ? (method ? `${u.task} · by ${method}` : u.task) : '—');
    set('path', u.path && u.path.length ? u.path.join(' → ') : '—');
    const pct = u.battery === undefined || u.battery === null ? null : u.battery * 100;
    const batt = card.querySelector('[data-field="battery"]');
    batt.querySelector('i').style.width = `${pct === null ? 0 : Math.max(0, Math.min(100, pct))}%`;
    batt.lastChild.textContent = pct === null ? ' —' : ` ${pct.toFixed(0)}%`;
  }
}
async function uavCommand(id, command) {
  try { await S.api.post(PATHS.uavCommand(id), { command }); logLocal(`sent ${command} to ${id}`); }
  catch (e) { logLocal(`${command} to ${id} refused: ${e.message}`, 'fault'); }
}

// ---------------------------------------------------------------- emergency land-all (two deliberate steps)
const landDialog = $('#land-dialog');
$('#land-all').addEventListener('click', () => {
  $('#land-word').value = ''; $('#land-hold').disabled = true; $('#land-status').textContent = '';
  landDialog.showModal();
});
$('#land-cancel').addEventListener('click', () => landDialog.close());
$('#land-word').addEventListener('input', () => { $('#land-hold').disabled = $('#land-word').value.trim().toUpperCase() !== 'LAND ALL'; });
(() => {
  const btn = $('#land-hold'), fill = btn.querySelector('.fill');
  let timer = null, t0 = 0, raf = 0;
  const HOLD_MS = 1500;
  const reset = () => { clearTimeout(timer); cancelAnimationFrame(raf); timer = null; fill.style.width = '0'; };
  const anim = () => { fill.style.width = `${Math.min(100, ((performance.now() - t0) / HOLD_MS) * 100)}%`; raf = requestAnimationFrame(anim); };
  btn.addEventListener('pointerdown', () => {
    if (btn.disabled) return;
    t0 = performance.now(); anim();
    timer = setTimeout(async () => {
      reset();
      try {
        await S.api.post(PATHS.landAll, { confirm: 'LAND ALL' });
        logLocal('EMERGENCY LAND ALL sent', 'fault');
        landDialog.close();
      } catch (e) { $('#land-status').textContent = `Land-all failed: ${e.message}`; }
    }, HOLD_MS);
  });
  for (const ev of ['pointerup', 'pointerleave', 'pointercancel']) btn.addEventListener(ev, reset);
})();

// ---------------------------------------------------------------- confirm dialog
function confirmDialog(title, text, okLabel = 'Confirm') {
  const d = $('#confirm-dialog');
  $('#confirm-title').textContent = title; $('#confirm-text').textContent = text; $('#confirm-ok').textContent = okLabel;
  return new Promise((resolve) => {
    d.addEventListener('close', () => resolve(d.returnValue === 'ok'), { once: true });
    d.returnValue = ''; d.showModal();
  });
}

// ---------------------------------------------------------------- events
const EVENT_CLASS = (k) => (/conflict/.test(k) ? 'conflict' : /drop|fault|error|lost|low_battery|abort|unresolved/.test(k) ? 'fault' : /sync|ready/.test(k) ? 'sync' : /assign/.test(k) ? 'assign' : '');
function describeEvent(e) {
  const d = e.data || {};
  const who = e.uav_id ?? '';
  switch (e.kind) {
    case 'assignment': return `${who} ${d.kind ?? ''} ${d.task ?? ''}: ${(d.path || []).join(' → ')}${d.hold_s ? ` (hold ${Number(d.hold_s).toFixed(1)} s)` : ''}${d.rerouted ? ' rerouted' : ''}`;
    case 'task_assigned': return `${who} assigned ${d.task} (node ${d.node})`;
    case 'task_completed': return `${who} completed ${d.task} (${d.done}/${d.total})`;
    case 'delivery_completed': return `${who} delivered at ${d.node}${d.sync ? ' (synchronised)' : ''}`;
    case 'conflict_detected': return `conflict found: ${d.conflict} between ${who} and ${d.other} at ${d.where} (t=${d.t}, ${d.distance} m)`;
    case 'conflict_resolved': return `conflict resolved for ${who}: ${d.how}${d.hold_s ? ` ${Number(d.hold_s).toFixed(1)} s` : ''} (${d.conflicts} found)`;
    case 'conflict_unresolved': return `conflict UNRESOLVED for ${who}`;
    case 'uav_ready': return `${who} ready at ${d.node} for the synchronised landing`;
    case 'sync_land': return `synchronised landing commanded: ${(d.uavs || []).join(' + ')}`;
    case 'sync_degraded': return `synchronised landing degraded: ${d.reason}`;
    case 'mission_state': return `mission ${e.mission_id}: ${d.from} → ${d.to}${d.reason ? ` (${d.reason})` : ''}`;
    case 'mission_created': return `mission ${e.mission_id} created`;
    case 'uav_dropped': return `${who} dropped: ${d.reason}`;
    case 'task_released': return `${d.task} released by ${who} (${d.reason})`;
    case 'link_up': return `${who} link up`;
    case 'link_down': return `${who} link down (${d.reason ?? ''})`;
    case 'graph_edited': return `graph edited: ${d.summary}`;
    case 'scenario_saved': return `scenario saved to ${d.path}`;
    case 'land_all': return `EMERGENCY LAND ALL (${d.reason})`;
    case 'operator_command': return `operator: ${d.command} → ${who}`;
    case 'node_reached': return `${who} reached ${d.node}`;
    default: return `${e.kind}${who ? ` ${who}` : ''} ${Object.keys(d).length ? JSON.stringify(d) : ''}`;
  }
}
function trackEvent(e) {
  const d = e.data || {};
  if (e.kind === 'assignment' && e.uav_id) {
    const u = S.uavs.get(e.uav_id) || { id: e.uav_id };
    u.task = d.task ?? d.kind; u.method = d.task ? (d.method ?? null) : null; u.path = d.path || []; S.uavs.set(e.uav_id, u); scheduleUavRender();
  } else if ((e.kind === 'uav_finished' || e.kind === 'uav_dropped') && e.uav_id) {
    const u = S.uavs.get(e.uav_id); if (u) { u.task = e.kind === 'uav_finished' ? 'finished' : 'dropped'; u.path = []; scheduleUavRender(); }
  } else if (e.kind === 'mission_state' && e.mission_id) {
    if (d.to === 'running' && !S.startedAt.has(e.mission_id)) S.startedAt.set(e.mission_id, e.t);
    if (d.to === 'completed' || d.to === 'aborted') S.endedAt.set(e.mission_id, e.t);
  }
}
function addEvent(e) {
  if (e.kind === 'node_reached' && !$('#ev-telemetry').checked) return;
  const t = new Date((e.t ?? Date.now() / 1000) * 1000).toLocaleTimeString();
  // warning and critical events are the server's alerts (watchdogs, fallbacks): shown as such
  const cls = e.severity === 'critical' ? 'alert critical' : e.severity === 'warning' ? 'alert warning' : EVENT_CLASS(e.kind);
  const li = el('li', { class: cls, dataset: { kind: e.kind, severity: e.severity ?? 'info' } }, `${t}  ${describeEvent(e)}`);
  const list = $('#events');
  list.prepend(li);
  while (list.children.length > 300) list.lastChild.remove();
}
function logLocal(text, cls = '') {
  const list = $('#events');
  list.prepend(el('li', { class: cls, dataset: { kind: 'local' } }, `${new Date().toLocaleTimeString()}  ${text}`));
}

let missionRefresh = null;
function noteLag(list, t) {
  // Seconds from the server stamping a message to the dashboard handling it (same host clock).
  if (!Number.isFinite(t)) return;
  list.push(Date.now() / 1000 - t);
  if (list.length > 500) list.shift();
}
function handleMessage(msg) {
  if (msg.type === 'telemetry') {
    noteLag(S.lag.telemetry, msg.t);
    for (const u of msg.uavs || []) upsertUav(u);
    scheduleUavRender();
  } else if (msg.type === 'event') {
    const e = msg.event;
    if (S.wsOpenedAt && Date.now() / 1000 - S.wsOpenedAt > 1) noteLag(S.lag.events, e.t); // skip the replay
    trackEvent(e);
    addEvent(e);
    if (e.mission_id && S.missions.has(e.mission_id) || e.kind === 'mission_created') {
      clearTimeout(missionRefresh);
      missionRefresh = setTimeout(() => (e.kind === 'mission_created' ? refreshMissions() : refreshMission(e.mission_id)), 30);
    }
    if (e.kind === 'scenario_loaded') loadCatalog();
  } else if (msg.type === 'error') {
    showLogin(msg.message);
  }
}
let uavRenderQueued = false;
function scheduleUavRender() {
  if (uavRenderQueued) return;
  uavRenderQueued = true;
  requestAnimationFrame(() => { uavRenderQueued = false; renderUavs(); });
}
function connectEvents() {
  const proto = location.protocol === 'https:' ? 'wss' : 'ws';
  // The token goes in the first message, never in the URL (URLs end up in access logs).
  const ws = new WebSocket(`${proto}://${location.host}${PATHS.events}`);
  S.ws = ws;
  ws.onopen = () => {
    ws.send(JSON.stringify({ type: 'auth', token: S.api.token }));
    S.wsOpen = true; S.wsOpenedAt = Date.now() / 1000; $('#link').textContent = 'live'; $('#link').className = 'badge on';
    if (S.wsDropped) { S.wsDropped = false; openScene(); } // a view serves one connection: the server may have restarted
  };
  ws.onmessage = (ev) => {
    let msg; try { msg = JSON.parse(ev.data); } catch { return; }
    if (Array.isArray(msg)) msg.forEach(handleMessage); else handleMessage(msg);
  };
  ws.onclose = () => {
    S.wsOpen = false; S.wsDropped = true; $('#link').textContent = 'offline'; $('#link').className = 'badge off';
    if (S.api) setTimeout(connectEvents, 1500);
  };
}

// ---------------------------------------------------------------- 3-D scene and maps
async function openScene() {
  try {
    // The view's secret arrives as an HttpOnly cookie scoped to its page; the URL holds only
    // its public handle. A view serves one websocket connection.
    const v = await S.api.post(PATHS.sceneViews);
    S.view = v.view_id;
    const proto = location.protocol === 'https:' ? 'wss' : 'ws';
    const wsUrl = `${proto}://${location.host}${v.websocket_path}`;
    $('#scene').src = `${v.page}?websocket=${encodeURIComponent(wsUrl)}`;
  } catch (e) { logLocal(`3-D scene unavailable: ${e.message}`, 'fault'); }
}
async function inspectMap(missionId) {
  if (!S.view) return;
  try { await S.api.post(PATHS.sceneInspect(S.view), { mission_id: missionId }); logLocal(`opened the map of ${missionId} in the 3-D scene`); }
  catch (e) { logLocal(`cannot open the map of ${missionId}: ${e.message}`, 'fault'); }
}
async function downloadPly(missionId) {
  try {
    const blob = await S.api.blob(PATHS.mapPly(missionId));
    const a = el('a', { href: URL.createObjectURL(blob), download: `${missionId}_map.ply` });
    document.body.append(a); a.click(); a.remove();
  } catch (e) { logLocal(`PLY of ${missionId} unavailable: ${e.message}`, 'fault'); }
}

// ---------------------------------------------------------------- timers and start-up
setInterval(() => { if (S.api) { renderProgress(); renderUavs(); } }, 500);
setInterval(() => { if (S.api) refreshUavs(); }, 1000); // authoritative link ages (telemetry_age_s)
setInterval(() => { if (S.api) refreshMissions(); }, 3000);

// A printed sign-in link carries the token in the fragment (#token=...), which browsers never
// send to the server; it is read once and wiped from the address bar and history.
const fromLink = new URLSearchParams(location.hash.slice(1)).get('token');
if (fromLink) history.replaceState(null, '', location.pathname + location.search);
const saved = fromLink || sessionStorage.getItem('coopsar_token');
if (saved) signIn(saved).catch(() => showLogin('Sign in again.'));
else showLogin();
