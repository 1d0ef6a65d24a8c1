// The dashboard of `physeme serve`: sign in with an API token, then three views —
// jobs (live), the physeme store and the 3D viewer. Bundled by build.mjs.

import { ApiError, getJson, onUnauthorized, setToken, token } from './api.js';
import { JobsView } from './jobs.js';
import { PhysemesView } from './physemes.js';
import { Viewer } from './viewer.js';

const $ = (id) => document.getElementById(id);

function showError(error) {
  const banner = $('error-banner');
  banner.textContent = error instanceof ApiError ? `${error.code}: ${error.message}` : String(error);
  banner.hidden = false;
  clearTimeout(showError.timer);
  showError.timer = setTimeout(() => { banner.hidden = true; }, 8000);
}

const views = {
  jobs: new JobsView({ onError: showError }),
  physemes: new PhysemesView({ onError: showError }),
  viewer: new Viewer({ onError: showError }),
};
let started = false;

function activate(name) {
  for (const tab of document.querySelectorAll('[data-tab]')) {
    tab.classList.toggle('active', tab.dataset.tab === name);
  }
  for (const key of Object.keys(views)) $(`view-${key}`).hidden = key !== name;
  if (name === 'physemes') views.physemes.show();
  if (name === 'viewer') views.viewer.show();
  if (location.hash !== `#${name}`) history.replaceState(null, '', `#${name}`);
}

async function signIn(candidate) {
  setToken(candidate);
  try {
    await getJson('/v1/jobs?limit=1');
  } catch (error) {
    setToken(null);
    $('login-error').textContent = error.message;
    return false;
  }
  $('login').hidden = true;
  $('app').hidden = false;
  if (!started) {
    started = true;
    views.jobs.start();
  }
  activate((location.hash || '#jobs').slice(1) in views ? location.hash.slice(1) || 'jobs' : 'jobs');
  return true;
}

onUnauthorized(() => {
  setToken(null);
  $('app').hidden = true;
  $('login').hidden = false;
  $('login-error').textContent = 'The token was refused (revoked?): sign in again.';
});

$('login-form').addEventListener('submit', (event) => {
  event.preventDefault();
  signIn($('login-token').value.trim());
});
$('sign-out').addEventListener('click', () => {
  setToken(null);
  location.reload();
});
for (const tab of document.querySelectorAll('[data-tab]')) {
  tab.addEventListener('click', () => activate(tab.dataset.tab));
}

if (token()) signIn(token());
document.body.dataset.loaded = 'true';
