// The physeme store: phones with their counts (GET /v1/physemes) and, for a chosen phone,
// its physemes' activation curves (GET /v1/dashboard/physemes/{phone}/curves).
//
// A server without /v1/physemes (404) shows a note instead of the table.

import { getJson } from './api.js';
import { linePlot } from './plot.js';

const $ = (id) => document.getElementById(id);

// Accepts the listing as an array or as {items | phones: [...]}, each entry naming its
// phone as `phone` or `label` and its count as `count`.
export function phoneRows(listing) {
  const items = Array.isArray(listing) ? listing : listing.items || listing.phones || [];
  return items
    .map((item) => ({
      phone: item.phone ?? item.label ?? item.name,
      count: item.count ?? item.physemes ?? item.n ?? 0,
    }))
    .filter((row) => row.phone !== undefined);
}

export class PhysemesView {
  constructor({ onError }) {
    this.onError = onError;
    this.loaded = false;
  }

  async show() {
    if (this.loaded) return;
    this.loaded = true;
    const status = $('physeme-status');
    let listing;
    try {
      listing = await getJson('/v1/physemes');
    } catch (error) {
      if (error.status === 404) {
        status.textContent = 'This server has no physeme store listing (GET /v1/physemes).';
        status.dataset.state = 'absent';
        return;
      }
      this.loaded = false;
      this.onError(error);
      return;
    }
    const rows = phoneRows(listing);
    const largest = Math.max(1, ...rows.map((r) => r.count));
    status.dataset.state = 'ok';
    status.textContent = rows.length
      ? `${rows.length} phones, ${rows.reduce((sum, r) => sum + r.count, 0)} physemes` +
        (listing.version !== undefined ? ` (set version ${listing.version})` : '')
      : 'The physeme store is empty (run `physeme physemes rebuild`).';
    $('phone-table').replaceChildren(
      ...rows.map((row) => {
        const tr = document.createElement('tr');
        tr.dataset.phone = row.phone;
        const name = document.createElement('td');
        name.textContent = row.phone;
        const count = document.createElement('td');
        count.textContent = row.count;
        const bar = document.createElement('td');
        const fill = document.createElement('div');
        fill.className = 'count-bar';
        fill.style.width = `${(100 * row.count) / largest}%`;
        bar.append(fill);
        tr.append(name, count, bar);
        tr.addEventListener('click', () => this.curves(row.phone));
        return tr;
      }),
    );
  }

  async curves(phone) {
    document.querySelectorAll('#phone-table tr').forEach((tr) => {
      tr.classList.toggle('selected', tr.dataset.phone === phone);
    });
    const box = $('physeme-curves');
    box.replaceChildren();
    try {
      const data = await getJson(`/v1/dashboard/physemes/${encodeURIComponent(phone)}/curves?limit=6`);
      $('physeme-curves-title').textContent =
        `/${data.label}/ — ${data.count} physemes in set ${data.set_version}` +
        (data.count > data.items.length ? ` (first ${data.items.length} shown)` : '');
      for (const item of data.items) {
        const figure = document.createElement('figure');
        const canvas = document.createElement('canvas');
        canvas.className = 'curve-plot';
        const caption = document.createElement('figcaption');
        caption.textContent =
          `${item.left_label ?? '·'} → ${data.label} → ${item.right_label ?? '·'} · ${item.take}` +
          ` · quality ${item.quality.toFixed(2)}`;
        figure.append(canvas, caption);
        box.append(figure);
        const muscles = item.activations[0]?.length ?? 0;
        const times = item.activations.map((_, i) => i / item.rate_hz);
        const series = [];
        let lowest = 0;  // Below 0: a muscle relaxing below its resting tone.
        for (let m = 0; m < muscles; m += 1) {
          series.push({ x: times, y: item.activations.map((row) => row[m]) });
          for (const row of item.activations) lowest = Math.min(lowest, row[m]);
        }
        linePlot(canvas, { series, xLabel: 's', yLabel: 'activation', yRange: [lowest, 1] });
      }
    } catch (error) {
      this.onError(error);
    }
  }
}
