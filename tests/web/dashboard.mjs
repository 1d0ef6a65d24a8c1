// Drives the dashboard in Debian's chromium (headless) with playwright-core, for
// tests/web/test_dashboard.py. One JSON object per stdout line:
//   {"event": "ready"}      the page shows the (pending) job: start the runner now
//   {"event": "done", ...}  what was observed (the test asserts on it)
// Configuration: one JSON argument {url, token, jobId, screenshots: [dirs], chromium}.
import { createRequire } from 'node:module';
import { copyFileSync, mkdirSync } from 'node:fs';
import { join } from 'node:path';

const config = JSON.parse(process.argv[2]);
const require = createRequire(join(config.webProject, 'package.json'));
const { chromium } = require('playwright-core');

const say = (object) => process.stdout.write(`${JSON.stringify(object)}\n`);
const sleep = (ms) => new Promise((resolve) => setTimeout(resolve, ms));

async function shoot(page, name, locator) {
  const [first, ...others] = config.screenshots;
  mkdirSync(first, { recursive: true });
  const path = join(first, name);
  if (locator) await locator.screenshot({ path });
  else await page.screenshot({ path, fullPage: true });
  for (const dir of others) {
    mkdirSync(dir, { recursive: true });
    copyFileSync(path, join(dir, name));
  }
  return path;
}

// Pixels of the WebGL canvas: share unlike the background, and the RGB values (for diffs).
async function canvasPixels(page) {
  return page.evaluate(() => {
    const source = document.getElementById('viewer-canvas');
    const copy = document.createElement('canvas');
    copy.width = 320;
    copy.height = Math.round((320 * source.height) / source.width);
    const g = copy.getContext('2d');
    g.drawImage(source, 0, 0, copy.width, copy.height);
    const { data } = g.getImageData(0, 0, copy.width, copy.height);
    const background = [data[0], data[1], data[2]];
    let unlike = 0;
    const rgb = [];
    for (let i = 0; i < data.length; i += 4) {
      const d = Math.abs(data[i] - background[0]) + Math.abs(data[i + 1] - background[1]) +
        Math.abs(data[i + 2] - background[2]);
      if (d > 24) unlike += 1;
      rgb.push(data[i], data[i + 1], data[i + 2]);
    }
    return { unlike: unlike / (data.length / 4), rgb };
  });
}

function meanDifference(a, b) {
  let sum = 0;
  for (let i = 0; i < a.length; i += 1) sum += Math.abs(a[i] - b[i]);
  return sum / a.length;
}

const browser = await chromium.launch({
  executablePath: config.chromium,
  headless: true,
  args: [
    '--no-sandbox',
    '--disable-dev-shm-usage',
    '--use-angle=swiftshader',
    '--enable-unsafe-swiftshader',
    '--ignore-gpu-blocklist',
  ],
});
const result = { event: 'done', console: [], pageErrors: [], failedRequests: [], foreignRequests: [] };
try {
  const page = await browser.newPage({ viewport: { width: 1400, height: 1000 } });
  page.on('console', (message) => {
    // Failed requests are reported by the browser as errors too: judged apart, below.
    if (message.type() === 'error' && !message.text().startsWith('Failed to load resource')) {
      result.console.push(message.text());
    }
  });
  page.on('pageerror', (error) => result.pageErrors.push(String(error)));
  // Everything the page loads must come from the server itself (bundled at set-up time).
  page.on('request', (request) => {
    const url = request.url();
    if (!url.startsWith(config.url) && !url.startsWith('data:')) result.foreignRequests.push(url);
  });
  page.on('response', (response) => {
    if (response.status() >= 400) {
      const url = new URL(response.url());
      result.failedRequests.push(`${response.status()} ${url.pathname}`);
    }
  });
  page.setDefaultTimeout(30000);

  await page.goto(`${config.url}/`);
  await page.waitForSelector('body[data-loaded="true"]');
  result.loginShown = await page.isVisible('#login-form');
  await page.fill('#login-token', 'phy_1_not-a-token');
  await page.click('#login-form button[type="submit"]');
  await page.waitForFunction(() => document.getElementById('login-error').textContent.length > 0);
  result.badTokenMessage = await page.textContent('#login-error');
  await page.fill('#login-token', config.token);
  await page.click('#login-form button[type="submit"]');
  await page.waitForSelector('#app:not([hidden])');

  // The job: pending until the test starts the runner.
  await page.waitForSelector(`#job-list tr[data-job-id="${config.jobId}"]`);
  await page.click(`#job-list tr[data-job-id="${config.jobId}"]`);
  await page.waitForFunction(() => document.getElementById('job-detail').dataset.snapshots >= 1);
  result.initialState = await page.getAttribute('#job-detail', 'data-state');
  say({ event: 'ready' });

  // Progress as the page shows it, until the job ends.
  const seen = [];
  let midRun = null;
  const deadline = Date.now() + config.jobTimeoutMs;
  for (;;) {
    // One look at the page: the progress and the tables as they were at that moment.
    const [state, done, total, plotted, shards, workers] = await page.evaluate(() => {
      const d = document.getElementById('job-detail').dataset;
      return [
        d.state,
        Number(d.framesDone),
        Number(d.framesTotal),
        Number(document.getElementById('residual-plot').dataset.frames || 0),
        [...document.querySelectorAll('#shard-table tr')].map((r) => r.dataset.shardState),
        [...document.querySelectorAll('#worker-table .health')].map((c) => c.textContent),
      ];
    });
    if (seen.length === 0 || seen[seen.length - 1] !== done) seen.push(done);
    // Mid-run (and once the residual plot has some frames): what a watcher sees.
    if (!midRun && total && done >= 0.25 * total && done < total && plotted > 0) {
      result.midRunShards = shards;
      result.midRunWorkers = workers;
      result.midRunFrames = done;
      midRun = await shoot(page, 'dashboard-running.png');
    }
    if (['completed', 'failed', 'cancelled'].includes(state)) {
      result.finalState = state;
      result.framesTotal = total;
      break;
    }
    if (Date.now() > deadline) {
      result.finalState = `timeout (last: ${state})`;
      break;
    }
    await sleep(40);
  }
  result.seen = seen;
  result.streamLabel = await page.textContent('#job-stream');
  await page
    .waitForFunction(
      (total) => Number(document.getElementById('residual-plot').dataset.frames) === total,
      result.framesTotal,
      { timeout: 15000 },
    )
    .catch(() => {});
  result.plotFrames = Number(await page.getAttribute('#residual-plot', 'data-frames'));
  result.plotPoints = Number(await page.getAttribute('#residual-plot', 'data-points'));
  result.shardStates = await page.$$eval('#shard-table tr', (rows) => rows.map((r) => r.dataset.shardState));
  result.residualText = await page.textContent('#job-residual');
  result.progressText = await page.textContent('#job-progress-text');
  result.screenshots = { running: midRun, dashboard: await shoot(page, 'dashboard.png') };

  // The physeme store.
  await page.click('[data-tab="physemes"]');
  await page.waitForFunction(() => document.getElementById('physeme-status').dataset.state);
  result.physemeState = await page.getAttribute('#physeme-status', 'data-state');
  result.physemeText = await page.textContent('#physeme-status');
  result.phoneRows = await page.$$eval('#phone-table tr', (rows) => rows.map((r) => r.dataset.phone));
  if (result.physemeState === 'ok' && result.phoneRows.length) {
    const phone = result.phoneRows.includes('s') ? 's' : result.phoneRows[0];
    await page.click(`#phone-table tr[data-phone="${phone}"]`);
    await page.waitForSelector('#physeme-curves canvas');
    result.curvePlots = await page.$$eval('#physeme-curves canvas', (c) => c.length);
    result.screenshots_physemes = await shoot(page, 'physemes.png');
  }

  // The viewer.
  await page.click('[data-tab="viewer"]');
  await page.waitForSelector('#viewer[data-ready="true"]');
  result.frameCount = Number(await page.getAttribute('#viewer', 'data-frame-count'));
  result.curvePoints = Number(await page.getAttribute('#viewer-curves', 'data-points'));
  const rest = await canvasPixels(page);
  result.meshCoverage = rest.unlike;
  const rendersBefore = Number(await page.getAttribute('#viewer', 'data-renders'));
  await page.click('#viewer-play');
  const frames = new Set();
  // Until ten different frames were seen and ten renders done (a loaded machine renders
  // slower: playback then skips frames, it keeps to the clock; the frame attribute can
  // lead its render by one), at most 20 s.
  const playUntil = Date.now() + 20000;
  const rendersSince = async () =>
    Number(await page.getAttribute('#viewer', 'data-renders')) - rendersBefore;
  while ((frames.size < 10 || (await rendersSince()) < 10) && Date.now() < playUntil) {
    frames.add(Number(await page.getAttribute('#viewer', 'data-frame')));
    await sleep(20);
  }
  result.playedFrames = [...frames].sort((a, b) => a - b);
  result.rendersWhilePlaying = await rendersSince();
  result.screenshots.viewer = await shoot(page, 'viewer.png', page.locator('#viewer'));
  await page.click('#viewer-play'); // pause
  result.playingAfterPause = await page.getAttribute('#viewer', 'data-playing');
  // Scrub to the frame of the largest activation: the skin must look different.
  await page.$eval('#viewer-scrub', (input, frame) => {
    input.value = String(frame);
    input.dispatchEvent(new Event('input', { bubbles: true }));
  }, config.peakFrame);
  result.scrubbedFrame = Number(await page.getAttribute('#viewer', 'data-frame'));
  const peak = await canvasPixels(page);
  result.peakVsRestDifference = meanDifference(rest.rgb, peak.rgb);
  await page.$eval('#viewer-scrub', (input) => {
    input.value = '0';
    input.dispatchEvent(new Event('input', { bubbles: true }));
  });
  result.restVsRestDifference = meanDifference(rest.rgb, (await canvasPixels(page)).rgb);
  result.screenshots.viewerPeak = null;
} catch (error) {
  result.error = String(error && error.stack ? error.stack : error);
} finally {
  await browser.close();
}
say(result);
