// Server events as sentences an operator reads (the raw JSON stays available behind a toggle).
const n1 = (v, unit = '') => (v === undefined || v === null || !Number.isFinite(Number(v)) ? '?' : `${Number(v).toFixed(1)}${unit}`);
const n2 = (v, unit = '') => (v === undefined || v === null || !Number.isFinite(Number(v)) ? '?' : `${Number(v).toFixed(2)}${unit}`);
const path = (p) => (p || []).join(' → ');
const pos = (p) => (Array.isArray(p) ? `(${p.map((v) => Number(v).toFixed(2)).join(', ')}) m` : '');

export function describeEvent(e) {
  const d = e.data || {};
  const who = e.uav_id ?? '';
  const m = e.mission_id ? `mission ${e.mission_id}` : 'the ground station';
  switch (e.kind) {
    case 'assignment': return `${who} was sent on ${d.kind ?? 'a'} ${d.task ?? ''} path ${path(d.path)}${d.hold_s ? `, holding ${n1(d.hold_s, ' s')} first` : ''}${d.rerouted ? ', rerouted around a conflict' : ''}.`;
    case 'task_assigned': return `${who} was assigned task ${d.task} at node ${d.node}.`;
    case 'task_completed': return `${who} completed task ${d.task} (${d.done} of ${d.total} done).`;
    case 'task_released': return `Task ${d.task} was taken back from ${who}: ${d.reason}.`;
    case 'task_reassigned': return `Task ${d.task} was reassigned to ${who}${d.previous ? ` from ${d.previous}` : ''} by the ${d.by}.`;
    case 'reassign_refused': return `Reassigning task ${d.task} to ${who} was refused: ${d.reason}.`;
    case 'delivery_completed': return `${who} delivered at ${d.node}${d.sync ? ' (synchronised)' : ''}.`;
    case 'conflict_detected': return `A ${d.conflict} conflict was found between ${who} and ${d.other} at ${d.where} (in ${n1(d.t, ' s')}, ${n2(d.distance, ' m')} apart).`;
    case 'conflict_resolved': return `The conflict of ${who} was resolved by ${d.how}${d.hold_s ? ` (${n1(d.hold_s, ' s')})` : ''}.`;
    case 'conflict_unresolved': return `A conflict of ${who} could NOT be resolved: ${(d.remaining || []).join('; ')}.`;
    case 'uav_ready': return `${who} is ready at ${d.node} for the synchronised landing.`;
    case 'sync_land': return `Synchronised landing commanded for ${(d.uavs || []).join(' and ')}.`;
    case 'sync_degraded': return `The synchronised landing is degraded: ${d.reason}.`;
    case 'mission_state': return `mission ${e.mission_id}: ${d.from} → ${d.to}${d.reason ? ` (${d.reason})` : ''}`;
    case 'mission_created': return `Mission ${e.mission_id} was created.`;
    case 'mission_restored': return `Mission ${e.mission_id} was restored after a server restart (${d.done} of ${d.total} tasks done).`;
    case 'start_refused': return `Starting ${m} was refused: ${d.reason}.`;
    case 'uav_dropped': return `${who} was dropped from ${m}: ${d.reason}.`;
    case 'uav_rejoined': return `${who} rejoined ${m}.`;
    case 'uav_waiting': return `${who} is waiting at ${d.node} for a task.`;
    case 'uav_finished': return `${who} finished at ${d.node} after ${n1(d.travelled, ' m')}.`;
    case 'link_up': return `${who} connected.`;
    case 'link_down': return `${who} disconnected${d.reason ? ` (${d.reason})` : ''}.`;
    case 'link_silent': return `${who}'s link is connected but silent for ${n1(d.silent_s, ' s')}.`;
    case 'link_active': return `${who}'s link carries frames again after ${n1(d.silent_s, ' s')}.`;
    case 'no_progress': return `${who} is stalled: no node reached for ${n1(d.idle_s, ' s')} on task ${d.task ?? '(return)'} (limit ${n1(d.limit_s, ' s')}).`;
    case 'pose_out_of_arena': return `${who}'s position estimate ${pos(d.position)} is implausible: ${d.reason}.`;
    case 'uav_collision': return `COLLISION: ${d.reason}.`;
    case 'separation_hold': return `${who} holds: ${d.other} ahead (${n2(d.distance_m, ' m')} apart, ${n2(d.predicted_m, ' m')} predicted in ${n2(d.in_s, ' s')}).`;
    case 'separation_resume': return `${who} goes on: clear of the other UAVs after ${n2(d.held_s, ' s')}.`;
    case 'separation_override': return `${who}: ${d.reason}.`;
    case 'separation_standoff': return `STAND-OFF: ${d.reason}; re-plan or move one by hand.`;
    case 'uav_separated': return `${who} and ${d.other} are apart again (${n2(d.distance_m, ' m')}).`;
    case 'pose_in_arena': return `${who}'s position estimate is back inside the arena.`;
    case 'tick_overrun': return `${who}'s control loop overran ${d.new} more tick(s) (${d.total} in all, worst ${n1(d.tick_max_ms, ' ms')}).`;
    case 'scan_buffer_overflow': return `${who} lost ${d.new} scan(s) (${d.total} in all)${d.where ? `: ${d.where}` : ''}.`;
    case 'scan_refused': return `A scan of ${who} was refused: ${d.reason ?? d.message ?? d.code ?? ''}.`;
    case 'autopilot_lost': return `${who} lost its autopilot: ${d.message ?? ''}.`;
    case 'offboard_lost': return `${who}: ${d.message ?? 'its autopilot left offboard control'}.`;
    case 'autopilot_restored': return `${who}'s autopilot is back.`;
    case 'edge_blocked': return `${who} reported edge ${d.a}–${d.b} blocked after ${n1(d.stalled_s, ' s')} without progress.`;
    case 'task_unreachable': return `${d.task ?? d.node ?? 'A task'} is unreachable: ${d.reason}.`;
    case 'allocator_fallback': return `The ${d.requested} allocator is unavailable; ${m} uses ${d.used} (${d.error}).`;
    case 'allocator_error': return `The allocator of ${m} erred: ${d.error}.`;
    case 'allocator_override': return `${who} was given ${d.task} instead: ${d.reason}.`;
    case 'planner_fallback': return `The planner of ${m} fell back: ${d.reason ?? d.message ?? JSON.stringify(d)}.`;
    case 'mavlink_rejected': return `${d.count ?? 1} MAVLink frame(s) from ${d.address} (system ${d.sysid}) were rejected: ${d.reason}.`;
    case 'mavlink_unsigned': return `MAVLink signing is OFF: ${d.reason}.`;
    case 'graph_edited': return `The graph was edited: ${d.summary}.`;
    case 'scenario_saved': return `The scenario was saved to ${d.path}.`;
    case 'scenario_loaded': return `Scenario ${d.name} was loaded.`;
    case 'land_all': return `EMERGENCY LAND ALL: ${d.reason}.`;
    case 'return_all': return `Return all: ${(d.sent || []).join(', ') || 'no UAV'} sent home${d.unreachable?.length ? `; not reachable: ${d.unreachable.join(', ')}` : ''}.`;
    case 'operator_command': return `The operator sent ${d.command.replace('_', ' ')} to ${who}.`;
    case 'node_reached': return `${who} reached ${d.node}.`;
    case 'alert_acknowledged': return `The ${d.by} acknowledged alert #${d.seq} (${d.alert.replaceAll('_', ' ')})${d.note ? `: ${d.note}` : ''}.`;
    case 'map_building': return `The map of ${m} is being merged.`;
    case 'map_built': return `The map of ${m} is merged (${Object.entries(d.points || {}).map(([k, v]) => `${k} ${Number(v).toLocaleString()} points`).join(', ')}).`;
    case 'map_failed': return `Merging the map of ${m} failed: ${d.error}.`;
    case 'map_uav_unregistered': return `${who}'s cloud was left out of the merged map of ${m}: ${d.reason}.`;
    case 'scans_restored': return `${d.scans} stored scans of ${m} were replayed (${Number(d.points).toLocaleString()} points, ${n1(d.seconds, ' s')}).`;
    default: {
      const text = e.kind.replaceAll('_', ' ');
      return `${text[0].toUpperCase()}${text.slice(1)}${who ? ` (${who})` : ''}${d.reason ? `: ${d.reason}` : d.message ? `: ${d.message}` : ''}.`;
    }
  }
}
