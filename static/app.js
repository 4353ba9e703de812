// coopsar operator dashboard: missions, UAVs, live events, progress, embedded 3-D scene.
import { Api, PATHS } from './api.js';
import { HeightPlot } from './plot.js';
import { describeEvent } from './events.js';
import { TargetList } from './targets.js';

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
  alerts: [], preflight: null, report: null,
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
  if (!S.targets) S.targets = new TargetList(S, $('#progress-card'));
  await Promise.allSettled([loadCatalog(), refreshMissions(), refreshUavs(), refreshAlerts()]);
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
    // Every mission of the database (history, from the store) and the live ones (in memory).
    const [past, live] = await Promise.all([S.api.get(PATHS.history), S.api.get(PATHS.missions)]);
    const liveIds = new Set(live.map((m) => m.id));
    for (const r of past) upsertMission({ ...r, archived: !liveIds.has(r.id) });
    for (const m of live) upsertMission({ ...m, archived: false });
    const ids = new Set([...past.map((m) => m.id), ...liveIds]);
    for (const id of [...S.missions.keys()]) if (!ids.has(id)) S.missions.delete(id);
    renderMissions();
  } catch (e) { if (e.status === 401) showLogin('Session expired: sign in again.'); }
}
async function refreshMission(id) {
  try { upsertMission(await S.api.get(PATHS.mission(id))); renderMissions(); } catch { /* next poll retries */ }
  if (S.report && S.report.id === id) showReport(id, false);
}
function focusMission() {
  const all = [...S.missions.values()];
  if (S.focus && S.missions.has(S.focus)) return S.missions.get(S.focus);
  return all.find((m) => m.state === 'running' || m.state === 'paused') || all[all.length - 1] || null;
}
function actionsFor(m) {
  const st = m.state;
  const a = [];
  if (m.archived) return a; // an earlier run's mission: read-only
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
  const sig = JSON.stringify([focus?.id, [...S.missions.values()].map((m) => [m.id, m.state, m.done, m.total, m.has_map, m.archived])]);
  renderProgress();
  renderReassign();
  schedulePreflight();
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
    if (m.state !== 'draft') {
      cells.push(el('button', { type: 'button', dataset: { action: 'report', mission: m.id }, onclick: () => showReport(m.id) }, 'Report'));
    }
    if ((m.state === 'completed' || m.state === 'aborted') && m.has_map !== false) {
      cells.push(el('button', { type: 'button', dataset: { action: 'inspect', mission: m.id }, onclick: () => inspectMap(m.id) }, 'Open map'));
      cells.push(el('button', { type: 'button', dataset: { action: 'ply', mission: m.id }, onclick: () => downloadPly(m.id) }, 'PLY'));
    }
    if (m.state === 'completed' || m.state === 'aborted') {
      cells.push(el('button', { type: 'button', title: 'Replay the flight in the 3-D scene (timeline in the panel)', dataset: { action: 'replay', mission: m.id }, onclick: () => replayFlight(m.id) }, 'Replay'));
    }
    if (m.state !== 'draft') {
      cells.push(el('button', { type: 'button', title: 'MCAP recording (opens in Foxglove)', dataset: { action: 'mcap', mission: m.id }, onclick: () => downloadFile(PATHS.recording(m.id), `coopsar_${m.id}.mcap`) }, 'MCAP'));
    }
    return el('tr', { class: focus && focus.id === m.id ? 'current' : '', dataset: { mission: m.id }, onclick: (ev) => { if (ev.target.tagName !== 'BUTTON') { S.focus = m.id; renderMissions(); } } },
      el('td', {}, m.id, el('div', { class: 'muted small' }, `${m.name ?? ''} · ${m.allocator ?? ''}${m.archived ? ' · earlier run' : ''}`)),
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
  } catch (e) {
    $('#mission-error').textContent = `${action} refused: ${e.message}`;
    if (action === 'start') { S.focus = m.id; refreshPreflight(); }
  }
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
  $('#p-elapsed').textContent = `${start ? fmtDuration((end ?? Date.now() / 1000) - start) : '0:00'} (min:s)`;
}


// ---------------------------------------------------------------- pre-start check (draft missions)
let preflightTimer = null;
function schedulePreflight() {
  const m = focusMission();
  const want = m && m.state === 'draft' && !m.archived;
  $('#preflight').hidden = !want;
  if (!want) { clearInterval(preflightTimer); preflightTimer = null; S.preflight = null; return; }
  if (!preflightTimer) { refreshPreflight(); preflightTimer = setInterval(refreshPreflight, 2000); }
}
async function refreshPreflight() {
  const m = focusMission();
  if (!m || m.state !== 'draft') return;
  try { S.preflight = await S.api.get(PATHS.preflight(m.id)); renderPreflight(); } catch { /* next tick */ }
}
const fmtPos = (p) => (p ? p.map((v) => Number(v).toFixed(2)).join(', ') : '—');
function renderPreflight() {
  const p = S.preflight;
  if (!p) return;
  $('#preflight').hidden = false;
  $('#pf-mission').textContent = p.mission_id;
  const v = $('#pf-verdict');
  v.textContent = p.ok ? 'ready to start' : 'cannot start'; v.className = `badge ${p.ok ? 'ok' : 'bad'}`;
  if (p.ok && /^start refused/.test($('#mission-error').textContent)) $('#mission-error').textContent = ''; // it no longer applies
  $('#pf-uavs').replaceChildren(...p.uavs.map((u) => el('tr', { dataset: { uav: u.id } },
    el('td', {}, u.id),
    el('td', { class: u.connected ? 'link-ok' : 'link-lost' }, u.connected ? 'connected' : 'not connected'),
    el('td', {}, fmtPos(u.position)),
    el('td', {}, u.altitude_m === null ? '—' : Number(u.altitude_m).toFixed(2)),
    el('td', {}, u.node ?? '—'),
    el('td', { class: u.implausible ? 'link-lost' : '' }, u.implausible ? `implausible: ${u.implausible}` : (u.position ? 'plausible' : '—')))));
  $('#pf-problems').replaceChildren(...p.problems.map((t) => el('li', {}, t)));
}

// ---------------------------------------------------------------- reports (any mission, also of earlier runs)
const fmtM = (v) => (v === null || v === undefined ? '—' : `${Number(v).toFixed(1)} m`);
const fmtS = (v) => (v === null || v === undefined ? '—' : `${fmtDuration(v)} (${Number(v).toFixed(1)} s)`);
async function showReport(id, scroll = true) {
  let r, map = null;
  try { r = await S.api.get(PATHS.report(id)); } catch (e) { $('#mission-error').textContent = `No report for ${id}: ${e.message}`; return; }
  try { map = await S.api.get(PATHS.map(id)); } catch { /* no map */ }
  S.report = r;
  $('#report-card').hidden = false;
  $('#r-mission').textContent = `${r.id} (${r.name}, ${r.state})`;
  const perUav = Object.entries(r.per_uav).map(([u, x]) => el('tr', {}, el('td', {}, u), el('td', {}, x.tasks_done.length), el('td', {}, fmtM(x.travelled_m)), el('td', {}, x.phase), el('td', {}, x.drop_reason || '')));
  const files = map ? Object.entries(map.files || {}) : [];
  $('#report').replaceChildren(el('div', { class: 'report' },
    el('dl', {},
      el('dt', {}, 'tasks done'), el('dd', { dataset: { field: 'done' } }, `${r.done} of ${r.total}`),
      el('dt', {}, 'duration'), el('dd', {}, fmtS(r.duration_s)),
      el('dt', {}, 'all tasks done after'), el('dd', {}, fmtS(r.tasks_done_s)),
      el('dt', {}, 'distance flown'), el('dd', {}, `${fmtM(r.total_travelled_m)} in all, longest ${fmtM(r.makespan_m)}`),
      el('dt', {}, 'conflicts'), el('dd', {}, `${r.conflicts_detected} found, ${r.conflicts_unresolved} unresolved`),
      el('dt', {}, 'allocator'), el('dd', {}, r.allocator),
      el('dt', {}, 'map'), el('dd', {}, map ? `${Number(map.points).toLocaleString()} points${map.merged ? ', merged' : ', not merged'}` : 'none')),
    el('table', { class: 'list small' }, el('thead', {}, el('tr', {}, el('th', {}, 'UAV'), el('th', {}, 'tasks'), el('th', {}, 'flown'), el('th', {}, 'phase'), el('th', {}, 'dropped'))), el('tbody', {}, perUav)),
    files.length ? el('div', { class: 'files' }, el('span', { class: 'muted small' }, 'Download:'),
      files.map(([name, url]) => el('button', { type: 'button', class: 'small-btn', dataset: { file: name, mission: id }, onclick: () => downloadFile(url, `${id}_${name}`) }, name))) : null,
    map ? el('button', { type: 'button', dataset: { action: 'report-inspect', mission: id }, onclick: () => inspectMap(id) }, 'Open map in the 3-D scene') : null));
  if (scroll) $('#report-card').scrollIntoView({ block: 'nearest' });
}
$('#r-close').addEventListener('click', () => { $('#report-card').hidden = true; S.report = null; });

// ---------------------------------------------------------------- reassign a task (running mission)
function renderReassign() {
  const m = focusMission();
  const form = $('#reassign-form');
  const running = m && m.state === 'running' && !m.archived && S.role === 'operator';
  form.hidden = !running;
  if (!running) return;
  const tasks = (m.tasks || []).filter((t) => t.status !== 'done');
  const tSel = $('#ra-task'), uSel = $('#ra-uav');
  const sig = JSON.stringify([m.id, tasks.map((t) => [t.id, t.uav]), (m.uavs || []).map((u) => u.id)]);
  if (form.dataset.sig === sig) return;
  form.dataset.sig = sig;
  const keepT = tSel.value, keepU = uSel.value;
  tSel.replaceChildren(...tasks.map((t) => el('option', { value: t.id }, `${t.id}${t.uav ? ` (${t.uav})` : ' (free)'}`)));
  uSel.replaceChildren(...(m.uavs || []).map((u) => el('option', { value: u.id }, u.id)));
  if ([...tSel.options].some((o) => o.value === keepT)) tSel.value = keepT;
  if ([...uSel.options].some((o) => o.value === keepU)) uSel.value = keepU;
}
$('#reassign-form').addEventListener('submit', async (ev) => {
  ev.preventDefault();
  const m = focusMission();
  $('#reassign-error').textContent = '';
  try {
    const r = await S.api.post(PATHS.reassign(m.id, $('#ra-task').value), { uav: $('#ra-uav').value });
    logLocal(`task ${r.task} reassigned to ${r.uav}${r.previous ? ` from ${r.previous}` : ''}: ${r.path.join(' → ')}`);
    await refreshMission(m.id);
  } catch (e) { $('#reassign-error').textContent = `Reassign refused: ${e.message}`; }
});

// ---------------------------------------------------------------- alerts
const RANK = { warning: 1, critical: 2 };
async function refreshAlerts() {
  try { S.alerts = await S.api.get(`${PATHS.alerts}?limit=200`); renderAlerts(); } catch { /* next poll */ }
}
let alertRefresh = null;
function alertsSoon() { clearTimeout(alertRefresh); alertRefresh = setTimeout(() => { refreshAlerts(); refreshUavs(); }, 150); }
function worstOpen() {
  const open = S.alerts.filter((a) => a.open);
  return open.reduce((best, a) => (!best || RANK[a.severity] > RANK[best.severity] ? a : best), null); // newest first
}
function renderAlerts() {
  const open = S.alerts.filter((a) => a.open);
  const worst = worstOpen();
  const banner = $('#alert-banner');
  banner.hidden = !worst;
  if (worst) {
    banner.className = `banner ${worst.severity}`;
    banner.dataset.seq = worst.seq;
    $('#alert-severity').textContent = worst.severity;
    $('#alert-text').textContent = `${new Date(worst.t * 1000).toLocaleTimeString()} ${describeEvent(worst)}`;
  }
  $('#alert-count').textContent = open.length;
  const showAcked = $('#al-acked').checked;
  const shown = S.alerts.filter((a) => a.open || showAcked);
  $('#alerts').replaceChildren(...shown.map((a) => el('li', { class: `${a.severity}${a.open ? '' : ' acked'}`, dataset: { seq: a.seq, kind: a.kind } },
    el('span', { class: 'sev' }, a.severity),
    el('span', { class: 'what' }, `${new Date(a.t * 1000).toLocaleTimeString()} ${describeEvent(a)}`,
      a.open ? null : el('span', { class: 'muted small' }, ` (acknowledged by ${a.acked_by}${a.ack_note ? `: ${a.ack_note}` : ''})`)),
    a.open && S.role === 'operator' ? el('button', { type: 'button', class: 'small-btn', dataset: { ack: a.seq }, onclick: () => ackAlert(a.seq) }, 'Acknowledge') : null)));
}
async function ackAlert(seq) {
  try { await S.api.post(PATHS.ack(seq), { note: 'acknowledged in the dashboard' }); }
  catch (e) { logLocal(`acknowledging alert #${seq} failed: ${e.message}`, 'fault'); }
  await refreshAlerts();
  await refreshUavs();
}
$('#alert-ack').addEventListener('click', () => { const w = worstOpen(); if (w) ackAlert(w.seq); });
$('#alert-show').addEventListener('click', () => { const c = $('#alerts-card'); c.hidden = !c.hidden; if (!c.hidden) c.scrollIntoView({ block: 'nearest' }); });
$('#al-acked').addEventListener('change', renderAlerts);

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
  if ('held' in u) merged.held = u.held;
  if ('alert' in u) merged.alert = u.alert;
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
      [['hold', 'Hold'], ['resume', 'Resume'], ['land', 'Land'], ['return_home', 'Return home']].map(([c, l]) =>
        el('button', { type: 'button', dataset: { command: c, uav: u.id }, onclick: () => uavCommand(u.id, c) }, l)))
    : null;
  return el('div', { class: 'uav', style: `--uav:${uavColor(u.id)}`, dataset: { uav: u.id } },
    el('h3', {}, u.id, el('span', { class: 'small', dataset: { field: 'link' } }, '')),
    el('p', { class: 'reasons', dataset: { field: 'reasons' } }, ''),
    el('dl', {},
      el('dt', {}, 'state'), field('state'),
      el('dt', {}, 'battery'), el('dd', { dataset: { field: 'battery' } }, el('span', { class: 'battery' }, el('i', {})), el('span', {}, '')),
      el('dt', {}, 'position (m)'), field('position'),
      el('dt', {}, 'altitude'), field('altitude'),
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
    const floor = S.scenario?.arena?.min?.[2] ?? 0;
    set('altitude', u.position ? `${(Number(u.position[2]) - floor).toFixed(2)} m` : '—');
    const level = u.alert?.level ?? 'ok';
    card.classList.toggle('level-warning', level === 'warning');
    card.classList.toggle('level-critical', level === 'critical');
    card.dataset.level = level;
    set('reasons', level === 'ok' ? '' : (u.alert?.reasons ?? []).join(' · '));
    const resume = card.querySelector('[data-command="resume"]');
    if (resume) { resume.hidden = !u.held; resume.classList.toggle('primary', !!u.held); }
    const hold = card.querySelector('[data-command="hold"]');
    if (hold) hold.textContent = u.held ? 'Held' : 'Hold';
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
  try { await S.api.post(PATHS.uavCommand(id), { command }); logLocal(`sent ${command.replace('_', ' ')} to ${id}`); }
  catch (e) { logLocal(`${command} to ${id} refused: ${e.message}`, 'fault'); }
  refreshUavs();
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

// ---------------------------------------------------------------- return all (confirmed)
$('#return-all').addEventListener('click', async () => {
  const ok = await confirmDialog('Return every UAV home?', 'Every connected UAV flies back to its home node now, and the running mission is paused so no new task goes out.', 'Return all');
  if (!ok) return;
  try {
    const r = await S.api.post(PATHS.returnAll, { confirm: 'RETURN ALL' });
    logLocal(`return all: ${r.sent.join(', ') || 'no UAV'} sent home${r.unreachable.length ? `; not reachable: ${r.unreachable.join(', ')}` : ''}`);
    refreshMissions();
  } catch (e) { logLocal(`return all refused: ${e.message}`, 'fault'); }
});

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
  const li = el('li', { class: cls, dataset: { kind: e.kind, severity: e.severity ?? 'info' } },
    el('span', { class: 'text' }, `${t}  ${describeEvent(e)}`), el('code', { class: 'raw' }, JSON.stringify(e)));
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
    S.targets?.onEvent(e);
    if (e.severity === 'warning' || e.severity === 'critical' || e.kind === 'alert_acknowledged') alertsSoon();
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
async function replayFlight(missionId) {
  if (!S.view) return;
  try {
    const r = await S.api.post(PATHS.sceneReplay(S.view), { mission_id: missionId });
    logLocal(`replaying ${missionId} in the 3-D scene (${r.duration.toFixed(1)} s of flight): Play, the time slider and the speed are in the panel's Replay folder`);
  } catch (e) { logLocal(`cannot replay ${missionId}: ${e.message}`, 'fault'); }
}
async function downloadFile(url, name) {
  try {
    const blob = await S.api.blob(url);
    const a = el('a', { href: URL.createObjectURL(blob), download: name });
    document.body.append(a); a.click(); a.remove();
  } catch (e) { logLocal(`${name} unavailable: ${e.message}`, 'fault'); }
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
setInterval(() => { if (S.api) refreshAlerts(); }, 5000);
$('#ev-raw').addEventListener('change', () => document.body.classList.toggle('raw-events', $('#ev-raw').checked));

// A printed sign-in link carries the token in the fragment (#token=...), which browsers never
// send to the server; it is read once and wiped from the address bar and history.
const fromLink = new URLSearchParams(location.hash.slice(1)).get('token');
if (fromLink) history.replaceState(null, '', location.pathname + location.search);
const saved = fromLink || sessionStorage.getItem('coopsar_token');
if (saved) signIn(saved).catch(() => showLogin('Sign in again.'));
else showLogin();
