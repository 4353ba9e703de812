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
  plot: null, startedAt: new Map(), lastEventSeq: 0,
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
  const [scen, alloc] = await Promise.allSettled([S.api.get(PATHS.scenarios), S.api.get(PATHS.allocators)]);
  S.scenarios = scen.status === 'fulfilled' ? normaliseList(scen.value, 'scenarios') : [];
  S.allocators = alloc.status === 'fulfilled' ? normaliseList(alloc.value, 'allocators') : [];
  const sSel = $('#c-scenario');
  sSel.replaceChildren(...S.scenarios.map((s) => el('option', { value: s.id ?? s.name }, s.name ?? s.id)));
  const aSel = $('#c-allocator');
  aSel.replaceChildren(...S.allocators.map((a) => {
    const name = typeof a === 'string' ? a : (a.name ?? a.id);
    return el('option', { value: name }, name + (a.default ? ' (default)' : ''));
  }));
  const def = S.allocators.find((a) => a.default);
  if (def) aSel.value = def.name ?? def.id;
  fillMissionKinds();
}
function normaliseList(v, key) { return Array.isArray(v) ? v : (v?.[key] ?? v?.items ?? []); }
function fillMissionKinds() {
  const s = S.scenarios.find((x) => (x.id ?? x.name) === $('#c-scenario').value);
  const ms = s?.missions ?? [];
  $('#c-mission').replaceChildren(...ms.map((m) => {
    const id = typeof m === 'string' ? m : m.id;
    return el('option', { value: id }, typeof m === 'string' ? m : `${m.id} (${m.type ?? m.kind ?? ''})`);
  }));
}
$('#c-scenario').addEventListener('change', fillMissionKinds);
$('#create-form').addEventListener('submit', async (ev) => {
  ev.preventDefault();
  $('#mission-error').textContent = '';
  try {
    const m = await S.api.post(PATHS.missions, {
      scenario: $('#c-scenario').value, mission: $('#c-mission').value, allocator: $('#c-allocator').value,
    });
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
  if (m.state === 'running' && !S.startedAt.has(m.id)) S.startedAt.set(m.id, m.started_at ?? m.started ?? Date.now() / 1000);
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
function renderMissions() {
  const body = $('#missions tbody');
  const focus = focusMission();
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
  renderProgress();
}
async function missionAction(m, action) {
  $('#mission-error').textContent = '';
  if (action === 'abort') {
    const ok = await confirmDialog('Abort mission?', `Abort ${m.name ?? m.id}? Every UAV is sent home and the mission cannot be resumed.`, 'Abort mission');
    if (!ok) return;
  }
  try {
    const r = await S.api.post(PATHS.missionAction(m.id, action), action === 'abort' ? { confirm: true, reason: 'aborted by operator' } : {});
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
  const start = m.started_at ?? S.startedAt.get(m.id);
  const end = m.ended_at ?? (m.state === 'running' || m.state === 'paused' ? Date.now() / 1000 : m.updated);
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
  const old = S.uavs.get(id) || { id };
  const merged = { ...old, ...u, id };
  const tel = u.telemetry ?? (u.position ? u : null);
  if (tel?.position) {
    merged.position = tel.position;
    merged.lastSeen = Date.now() / 1000 - (u.age_s ?? 0);
    S.plot?.add(id, uavColor(id), tel.t ?? tel.stamp ?? Date.now() / 1000, tel.position[2]);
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
  const connected = u.connected ?? u.online ?? Number.isFinite(age);
  if (!connected || !Number.isFinite(age)) return ['lost', 'no link', age];
  if (age > 3) return ['lost', `lost (${age.toFixed(1)} s)`, age];
  if (age > 1) return ['stale', `stale (${age.toFixed(1)} s)`, age];
  return ['ok', `ok (${age.toFixed(1)} s)`, age];
}
function renderUavs() {
  const box = $('#uavs');
  const cards = [...S.uavs.values()].map((u) => {
    const [cls, text] = linkStatus(u);
    const p = u.position ? u.position.map((v) => Number(v).toFixed(2)).join(', ') : '—';
    const batt = u.battery ?? u.telemetry?.battery;
    const pct = batt === undefined || batt === null ? null : (batt <= 1 ? batt * 100 : batt);
    const task = u.task ?? u.current_task ?? u.assignment?.task ?? '—';
    const path = u.path ?? u.assignment?.nodes ?? [];
    const cmds = S.role === 'operator'
      ? el('div', { class: 'cmds' },
        [['hold', 'Hold'], ['land', 'Land'], ['return_home', 'Return home']].map(([c, l]) =>
          el('button', { type: 'button', dataset: { command: c, uav: u.id }, onclick: () => uavCommand(u.id, c) }, l)))
      : null;
    return el('div', { class: 'uav', style: `--uav:${uavColor(u.id)}`, dataset: { uav: u.id } },
      el('h3', {}, u.id, el('span', { class: `link-${cls} small`, dataset: { field: 'link' } }, text)),
      el('dl', {},
        el('dt', {}, 'state'), el('dd', { dataset: { field: 'state' } }, [u.mode ?? u.telemetry?.mode, u.phase, u.landed ? 'landed' : (u.armed ? 'armed' : null)].filter(Boolean).join(' · ') || '—'),
        el('dt', {}, 'battery'), el('dd', {}, pct === null ? '—' : [el('span', { class: 'battery' }, el('i', { style: `width:${Math.max(0, Math.min(100, pct))}%` })), ` ${pct.toFixed(0)}%`]),
        el('dt', {}, 'position'), el('dd', { dataset: { field: 'position' } }, p),
        el('dt', {}, 'task'), el('dd', {}, task),
        el('dt', {}, 'path'), el('dd', {}, path.length ? path.join(' → ') : '—')),
      cmds);
  });
  box.replaceChildren(...cards);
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
$('#land-word').addEventListener('input', () => { $('#land-hold').disabled = $('#land-word').value.trim().toUpperCase() !== 'LAND'; });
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
        await S.api.post(PATHS.landAll, { confirm: true });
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
  switch (e.kind) {
    case 'task_assigned': return `${e.uav_id} assigned ${d.task} (node ${d.node})`;
    case 'task_completed': return `${e.uav_id} completed ${d.task ?? d.node ?? ''}`;
    case 'conflict_detected': return `conflict ${d.kind ?? ''} ${d.uavs ?? e.uav_id ?? ''} ${d.node ?? d.edge ?? ''}`.trim();
    case 'conflict_resolved': return `conflict resolved: ${d.resolution ?? d.action ?? ''} ${e.uav_id ?? ''} ${d.hold_s ? `hold ${Number(d.hold_s).toFixed(1)} s` : ''}`.trim();
    case 'uav_ready': return `${e.uav_id} ready at ${d.node ?? ''} (synchronised)`;
    case 'sync_land': return `synchronised landing: ${(d.uavs || []).join(' + ')}`;
    case 'mission_state': return `mission ${e.mission_id}: ${d.from ?? ''} → ${d.to ?? ''}${d.reason ? ` (${d.reason})` : ''}`;
    case 'uav_dropped': return `${e.uav_id} dropped: ${d.reason ?? ''}`;
    case 'graph_edit': return `graph edit: ${d.summary ?? ''} (${d.source ?? ''})`;
    default: return `${e.kind}${e.uav_id ? ` ${e.uav_id}` : ''} ${Object.keys(d).length ? JSON.stringify(d) : ''}`;
  }
}
function addEvent(e) {
  if (e.kind === 'node_reached' && !$('#ev-telemetry').checked) return;
  const t = new Date((e.t ?? Date.now() / 1000) * 1000).toLocaleTimeString();
  const li = el('li', { class: EVENT_CLASS(e.kind), dataset: { kind: e.kind } }, `${t}  ${describeEvent(e)}`);
  const list = $('#events');
  list.prepend(li);
  while (list.children.length > 300) list.lastChild.remove();
}
function logLocal(text, cls = '') {
  const list = $('#events');
  list.prepend(el('li', { class: cls, dataset: { kind: 'local' } }, `${new Date().toLocaleTimeString()}  ${text}`));
}

let missionRefresh = null;
function handleMessage(msg) {
  const type = msg.type ?? (msg.kind ? 'event' : null);
  if (type === 'telemetry' || type === 'uav') {
    upsertUav({ ...(msg.uav ?? msg), id: msg.uav_id ?? msg.id ?? msg.uav?.id, lastSeen: Date.now() / 1000, age_s: 0 });
    scheduleUavRender();
  } else if (type === 'uavs') {
    for (const u of msg.uavs || []) upsertUav(u);
    scheduleUavRender();
  } else if (type === 'mission' || type === 'snapshot') {
    upsertMission(msg.mission ?? msg.snapshot ?? msg); renderMissions();
  } else if (type === 'event' || msg.kind) {
    const e = msg.event ?? msg;
    addEvent(e);
    if (e.mission_id) {
      clearTimeout(missionRefresh);
      missionRefresh = setTimeout(() => refreshMission(e.mission_id), 50);
    }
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
  const ws = new WebSocket(`${proto}://${location.host}${PATHS.events}?token=${encodeURIComponent(S.api.token)}`);
  S.ws = ws;
  ws.onopen = () => { S.wsOpen = true; $('#link').textContent = 'live'; $('#link').className = 'badge on'; };
  ws.onmessage = (ev) => {
    let msg; try { msg = JSON.parse(ev.data); } catch { return; }
    if (Array.isArray(msg)) msg.forEach(handleMessage); else handleMessage(msg);
  };
  ws.onclose = () => {
    S.wsOpen = false; $('#link').textContent = 'offline'; $('#link').className = 'badge off';
    if (S.api) setTimeout(connectEvents, 1500);
  };
}

// ---------------------------------------------------------------- 3-D scene and maps
async function openScene() {
  try {
    const v = await S.api.post(PATHS.sceneViews);
    S.view = v.view_id;
    const proto = location.protocol === 'https:' ? 'wss' : 'ws';
    const wsUrl = `${proto}://${location.host}${v.websocket_path}`;
    $('#scene').src = `${v.page}&websocket=${encodeURIComponent(wsUrl)}`;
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
setInterval(() => { if (S.api) { renderProgress(); document.querySelectorAll('[data-field="link"]').forEach((n) => { const u = S.uavs.get(n.closest('.uav').dataset.uav); if (u) { const [cls, text] = linkStatus(u); n.textContent = text; n.className = `link-${cls} small`; } }); } }, 500);
setInterval(() => { if (S.api) { refreshMissions(); if (!S.wsOpen) refreshUavs(); } }, 3000);

const saved = sessionStorage.getItem('coopsar_token') || new URLSearchParams(location.hash.slice(1)).get('token');
if (saved) signIn(saved).catch(() => showLogin('Sign in again.'));
else showLogin();
