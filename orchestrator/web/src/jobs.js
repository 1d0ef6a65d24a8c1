// The jobs view: the job list, and one job live — progress, shards, workers, residuals.
//
// A selected job is followed through its event stream (/v1/dashboard/jobs/{id}/events);
// each snapshot redraws the progress, the shard and worker tables, and (at most every
// second) refetches the frame results to redraw the residual plot.

import { getJson, readEvents } from './api.js';
import { linePlot } from './plot.js';

const LIST_REFRESH_MS = 5000;
const PLOT_REFRESH_MS = 1000;
// Frames fetched for the residual plot (a CPU-year job has far more; the plot shows the first).
const MAX_PLOT_FRAMES = 20000;

const $ = (id) => document.getElementById(id);

function el(tag, attributes = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attributes)) {
    if (key === 'class') node.className = value;
    else if (key.startsWith('data-')) node.setAttribute(key, value);
    else node[key] = value;
  }
  for (const child of children) node.append(child instanceof Node ? child : String(child ?? ''));
  return node;
}

function duration(seconds) {
  if (seconds === null || seconds === undefined) return '—';
  if (seconds < 90) return `${seconds.toFixed(0)} s`;
  if (seconds < 5400) return `${(seconds / 60).toFixed(1)} min`;
  if (seconds < 172800) return `${(seconds / 3600).toFixed(1)} h`;
  return `${(seconds / 86400).toFixed(1)} d`;
}

function when(iso) {
  return iso ? new Date(iso).toLocaleString() : '—';
}

export class JobsView {
  constructor({ onError }) {
    this.onError = onError;
    this.selected = null;
    this.abort = null;
    this.frames = [];
    this.lastPlotAt = 0;
    this.plotPending = null;
    this.snapshots = 0;
  }

  start() {
    this.refreshList();
    this.listTimer = setInterval(() => this.refreshList(), LIST_REFRESH_MS);
  }

  async refreshList() {
    try {
      const page = await getJson('/v1/jobs?limit=50');
      const body = $('job-list');
      body.replaceChildren(
        ...page.items.map((job) => {
          const total = job.frames_total || 0;
          const done = job.frames_done + job.frames_failed;
          const row = el(
            'tr',
            { class: job.id === this.selected ? 'selected' : '', 'data-job-id': job.id },
            el('td', {}, job.id),
            el('td', {}, job.kind),
            el('td', {}, el('span', { class: `state state-${job.state}` }, job.state)),
            el('td', {}, total ? `${done} / ${total}` : '—'),
            el('td', {}, when(job.created_at)),
          );
          row.addEventListener('click', () => this.select(job.id));
          return row;
        }),
      );
      $('job-list-empty').hidden = page.items.length > 0;
      if (this.selected === null && page.items.length) this.select(page.items[0].id);
    } catch (error) {
      this.onError(error);
    }
  }

  select(jobId) {
    if (this.abort) this.abort.abort();
    this.selected = jobId;
    this.frames = [];
    this.snapshots = 0;
    document.querySelectorAll('#job-list tr').forEach((row) => {
      row.classList.toggle('selected', Number(row.dataset.jobId) === jobId);
    });
    $('job-detail').hidden = false;
    $('job-title').textContent = `Job ${jobId}`;
    this.follow(jobId);
  }

  async follow(jobId) {
    const abort = new AbortController();
    this.abort = abort;
    let ended = false;
    while (!abort.signal.aborted && !ended) {
      try {
        $('job-stream').textContent = 'live';
        await readEvents(
          `/v1/dashboard/jobs/${jobId}/events`,
          (name, data) => {
            if (name === 'snapshot') this.show(JSON.parse(data));
            else if (name === 'end') ended = true;
          },
          { signal: abort.signal },
        );
      } catch (error) {
        if (abort.signal.aborted) return;
        this.onError(error);
        if (error.status === 404 || error.status === 401) return;
      }
      if (!ended && !abort.signal.aborted) {
        $('job-stream').textContent = 'reconnecting…';
        await new Promise((resolve) => setTimeout(resolve, 2000));
      }
    }
    if (ended) $('job-stream').textContent = 'finished';
  }

  show(snapshot) {
    const { job, shards, workers } = snapshot;
    this.snapshots += 1;
    const committed = job.frames_done + job.frames_failed;
    const percent = (100 * job.fraction).toFixed(1);
    const detail = $('job-detail');
    detail.dataset.state = job.state;
    detail.dataset.framesDone = String(job.frames_done);
    detail.dataset.framesTotal = String(job.frames_total);
    detail.dataset.snapshots = String(this.snapshots);
    $('job-state').textContent = job.state;
    $('job-state').className = `state state-${job.state}`;
    $('job-bar').style.width = `${percent}%`;
    $('job-progress-text').textContent = job.frames_total
      ? `${committed} / ${job.frames_total} frames (${percent} %)` +
        (job.frames_failed ? `, ${job.frames_failed} failed` : '')
      : 'shards not planned yet';
    $('job-rate').textContent = job.frames_per_second
      ? `${job.frames_per_second.toFixed(2)} frames/s`
      : '—';
    $('job-eta').textContent = duration(job.eta_seconds);
    $('job-residual').textContent = job.residual
      ? `mean ${job.residual.mean.toFixed(3)} mm · p90 ${job.residual.p90.toFixed(3)} mm · ` +
        `max ${job.residual.max.toFixed(3)} mm`
      : '—';
    $('job-error').textContent = job.error || '';
    $('job-takes').textContent = job.takes.map((t) => `${t.name} (${t.frame_count})`).join(', ');
    const row = document.querySelector(`#job-list tr[data-job-id="${job.id}"]`);
    if (row) {
      row.children[2].replaceChildren(el('span', { class: `state state-${job.state}` }, job.state));
      row.children[3].textContent = job.frames_total ? `${committed} / ${job.frames_total}` : '—';
    }

    $('shard-table').replaceChildren(
      ...shards.map((s) => {
        const span = s.end - s.commit_start;
        const share = span ? (100 * s.frames_committed) / span : 0;
        return el(
          'tr',
          { 'data-shard-state': s.state },
          el('td', {}, s.position),
          el('td', {}, s.take),
          el('td', {}, `${s.commit_start}–${s.end - 1}`),
          el('td', {}, el('span', { class: `state state-${s.state}` }, s.state)),
          el(
            'td',
            {},
            el('div', { class: 'mini-bar' }, el('div', { style: `width:${share.toFixed(0)}%` })),
            ` ${s.frames_committed}/${span}`,
          ),
          el('td', {}, s.attempts),
          el('td', { class: 'mono' }, s.worker_id || '—'),
          el('td', { class: 'error' }, s.error || ''),
        );
      }),
    );
    $('worker-table').replaceChildren(
      ...(workers.length
        ? workers.map((w) =>
            el(
              'tr',
              {},
              el('td', { class: 'mono' }, w.worker_id),
              el('td', {}, el('span', { class: `health health-${w.status}` }, w.status)),
              el('td', {}, w.running_shards),
              el('td', {}, w.finished_shards),
              el('td', {}, w.failed_attempts),
              el('td', {}, w.heartbeat_age_s === null ? '—' : `${w.heartbeat_age_s.toFixed(1)} s ago`),
            ),
          )
        : [el('tr', {}, el('td', { colSpan: 6, class: 'muted' }, 'no worker has claimed a shard yet'))]),
    );
    this.schedulePlot(job);
  }

  schedulePlot(job) {
    const committed = job.frames_done + job.frames_failed;
    if (committed === this.frames.length && this.frames.length) return;
    const wait = Math.max(0, this.lastPlotAt + PLOT_REFRESH_MS - Date.now());
    clearTimeout(this.plotPending);
    this.plotPending = setTimeout(() => this.refreshFrames(job.id), wait);
  }

  async refreshFrames(jobId) {
    this.lastPlotAt = Date.now();
    try {
      const frames = [];
      let cursor = null;
      do {
        const query = new URLSearchParams({ limit: '1000' });
        if (cursor) query.set('cursor', cursor);
        const page = await getJson(`/v1/jobs/${jobId}/frames?${query}`);
        frames.push(...page.items);
        cursor = page.next_cursor;
      } while (cursor && frames.length < MAX_PLOT_FRAMES);
      if (jobId !== this.selected) return;
      this.frames = frames;
      this.drawResiduals();
    } catch (error) {
      this.onError(error);
    }
  }

  drawResiduals() {
    const byTake = new Map();
    for (const f of this.frames) {
      if (!byTake.has(f.take)) byTake.set(f.take, { x: [], y: [], max: [] });
      const s = byTake.get(f.take);
      // Frames not committed yet (another shard's range) leave a gap, not a line across.
      if (s.x.length && f.frame > s.x[s.x.length - 1] + 1) {
        s.x.push(f.frame - 1);
        s.y.push(NaN);
        s.max.push(NaN);
      }
      s.x.push(f.frame);
      s.y.push(f.status === 'failed' ? NaN : f.marker_rms_mm);
      s.max.push(f.status === 'failed' ? NaN : f.marker_max_mm);
    }
    const series = [];
    for (const [take, s] of byTake) {
      series.push({ x: s.x, y: s.y, label: `${take} rms`, dots: s.x.length < 400 });
      series.push({ x: s.x, y: s.max, label: `${take} max`, color: '#bbb' });
    }
    const canvas = $('residual-plot');
    const points = linePlot(canvas, {
      series,
      xLabel: 'frame',
      yLabel: 'marker residual (mm)',
      xInteger: true,
    });
    canvas.dataset.points = String(points);
    canvas.dataset.frames = String(this.frames.length);
    const failed = this.frames.filter((f) => f.status === 'failed').length;
    $('residual-caption').textContent =
      `${this.frames.length} frames plotted` + (failed ? `, ${failed} failed (gaps)` : '');
  }
}
