// The REST service from the page: the token, JSON requests, raw arrays, the live stream.
//
// The token lives in this tab's sessionStorage and travels as `Authorization: Bearer`,
// never in a URL. Errors come back as ApiError with the service's {code, message}.

const TOKEN_KEY = 'physeme.token';

export class ApiError extends Error {
  constructor(status, code, message) {
    super(message);
    this.status = status;
    this.code = code;
  }
}

export function token() {
  return sessionStorage.getItem(TOKEN_KEY);
}

export function setToken(value) {
  if (value) sessionStorage.setItem(TOKEN_KEY, value);
  else sessionStorage.removeItem(TOKEN_KEY);
}

function headers(extra = {}) {
  const result = { ...extra };
  const current = token();
  if (current) result.Authorization = `Bearer ${current}`;
  return result;
}

// Listeners told when the service refuses the token (the page then asks for another).
const unauthorizedListeners = [];
export function onUnauthorized(listener) {
  unauthorizedListeners.push(listener);
}

async function failure(response) {
  let info = {};
  try {
    info = (await response.json()).error || {};
  } catch {
    // not a JSON body: keep the status text
  }
  const error = new ApiError(
    response.status,
    info.code || `http_${response.status}`,
    info.message || `${response.status} ${response.statusText}`,
  );
  if (response.status === 401) unauthorizedListeners.forEach((listener) => listener(error));
  return error;
}

export async function getJson(path, { signal } = {}) {
  const response = await fetch(path, { headers: headers({ Accept: 'application/json' }), signal });
  if (!response.ok) throw await failure(response);
  return response.json();
}

export async function getArrayBuffer(url, { signal } = {}) {
  const response = await fetch(url, { headers: headers(), signal });
  if (!response.ok) throw await failure(response);
  return response.arrayBuffer();
}

// Reads a text/event-stream response; calls onEvent(name, data) per event. Resolves when
// the server closes the stream, rejects on an HTTP error or when `signal` aborts.
export async function readEvents(path, onEvent, { signal } = {}) {
  const response = await fetch(path, {
    headers: headers({ Accept: 'text/event-stream' }),
    signal,
    cache: 'no-store',
  });
  if (!response.ok) throw await failure(response);
  const reader = response.body.pipeThrough(new TextDecoderStream()).getReader();
  let buffer = '';
  for (;;) {
    const { value, done } = await reader.read();
    if (done) return;
    buffer += value.replace(/\r\n?/g, '\n');
    let end;
    while ((end = buffer.indexOf('\n\n')) >= 0) {
      const block = buffer.slice(0, end);
      buffer = buffer.slice(end + 2);
      let name = 'message';
      const data = [];
      for (const line of block.split('\n')) {
        if (!line || line.startsWith(':')) continue;
        const colon = line.indexOf(':');
        const field = colon < 0 ? line : line.slice(0, colon);
        const text = colon < 0 ? '' : line.slice(colon + 1).replace(/^ /, '');
        if (field === 'event') name = text;
        else if (field === 'data') data.push(text);
      }
      if (data.length) onEvent(name, data.join('\n'));
    }
  }
}
