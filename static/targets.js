// Search results in the dashboard: the focused mission's targets (kind, position, confidence,
// which UAV saw it and when), with Confirm / Reject for operators. Kept in its own module:
// app.js only creates it and forwards the target events.
const KINDS = new Set(['target_found', 'target_updated', 'target_reviewed']);
const fmt = (p) => `(${p.map((v) => Number(v).toFixed(2)).join(', ')})`;

export class TargetList {
  constructor(S, anchor) {
    this.S = S;
    this.mission = null;
    this.timer = null;
    this.card = document.createElement('div');
    this.card.className = 'card';
    this.card.id = 'targets-card';
    this.card.innerHTML = `<h2>Targets <span id="t-mission" class="muted"></span></h2>
      <p id="t-error" class="error" role="alert"></p>
      <table class="list" id="targets"><thead><tr><th>Target</th><th>Kind</th><th>Position (m)</th><th>Confidence</th>
      <th>Seen by</th><th>First seen</th><th>Status</th><th></th></tr></thead><tbody></tbody></table>
      <p class="muted small" id="t-empty">No target detected yet.</p>`;
    anchor.after(this.card);
  }

  onEvent(e) {
    if (!KINDS.has(e.kind) || !e.mission_id) return;
    this.mission = e.mission_id;
    clearTimeout(this.timer);
    this.timer = setTimeout(() => this.refresh(), 50);
  }

  async refresh(mission = this.mission) {
    if (!mission) return;
    this.mission = mission;
    try {
      const list = await this.S.api.get(`/api/missions/${encodeURIComponent(mission)}/targets`);
      this.render(list);
      this.card.querySelector('#t-error').textContent = '';
    } catch (err) {
      this.card.querySelector('#t-error').textContent = `Targets: ${err.message}`;
    }
  }

  render(list) {
    this.card.querySelector('#t-mission').textContent = this.mission || '';
    this.card.querySelector('#t-empty').hidden = list.length > 0;
    const body = this.card.querySelector('tbody');
    body.replaceChildren(...list.map((t) => this.row(t)));
  }

  row(t) {
    const tr = document.createElement('tr');
    tr.dataset.target = t.id;
    tr.className = `target ${t.status}`;
    const seen = t.seen_by.length ? t.seen_by.join(', ') : 'final map';
    const cells = [t.id, t.pose ? `${t.kind} (${t.pose})` : t.kind, fmt(t.position), Number(t.confidence).toFixed(2),
      seen, `${Number(t.first_seen).toFixed(1)} s by ${t.first_by}`,
      t.delivery ? `${t.status} · deliver via ${t.delivery.node}` : t.status];
    for (const c of cells) { const td = document.createElement('td'); td.textContent = c; tr.append(td); }
    const act = document.createElement('td');
    if (this.S.role === 'operator' && t.status === 'detected') {
      for (const [status, label] of [['confirmed', 'Confirm'], ['rejected', 'Reject']]) {
        const b = document.createElement('button');
        b.type = 'button'; b.className = 'small-btn'; b.textContent = label;
        b.addEventListener('click', () => this.review(t.id, status));
        act.append(b);
      }
    }
    tr.append(act);
    return tr;
  }

  async review(id, status) {
    try {
      await this.S.api.post(`/api/missions/${encodeURIComponent(this.mission)}/targets/${encodeURIComponent(id)}/review`, { status });
      await this.refresh();
    } catch (err) {
      this.card.querySelector('#t-error').textContent = `Review of ${id}: ${err.message}`;
    }
  }
}
