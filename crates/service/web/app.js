// The mirrorview web display: pulls the newest frame of the chosen view, one request per frame
// shown (a slow tab asks less often and skips frames), as H.264 decoded by WebCodecs where the
// browser has it (`?encoding=jpeg` asks for JPEG; without VideoDecoder, or where it cannot
// decode H.264, the page falls back to JPEG and says why), and follows the vehicle state and the
// units' status as Server-Sent Events. The image is marked STALE, in text over it, whenever no
// new frame has come for `stale_ms` (the server's setting), and the mark goes only with a new
// frame: a frozen image is never shown as live. `window.mirrorview` holds what it showed, for
// tests.
'use strict';

const mv = (window.mirrorview = {
  view: 'auto', // what is asked for
  frames: 0, // frames shown
  last: null, // the shown frame's metadata (X-Mirrorview-Frame)
  shownMs: [], // when frames were shown (ms since the epoch), the last 2 s
  latencies: [], // capture → shown in this page (ms), the last 600 frames
  vehicle: null,
  status: null,
  views: [],
  error: '',
  changes: [], // each change of the shown (view, reason, signal), with when it was shown
  vehicleLog: [], // each vehicle state received, with when
  staleMs: 300, // the server's service.web.stale_ms, once /api/views answered
  stale: true, // whether the image is marked STALE now
  staleLog: [], // each change of the mark: {stale, at}
  lastFrameAt: null, // when the last new frame was drawn (ms since the epoch)
  session: '', // the server-issued session id
  blindSpot: null, // the camera monitor's last status (the `blindspot` event)
  blindSpotAt: null, // when it came (ms since the epoch)
  blindSpotLog: [], // each change of a side's shown state: {side, state, at}
  shownBlindSpot: { left: '', right: '' }, // what the page shows per side now
  encoding: '', // 'h264' or 'jpeg', once chosen
  codec: '', // the H.264 stream's codec string (avc1.PPCCLL, from its SPS)
  fallback: '', // why the page shows JPEG ('' when it shows H.264)
  decodeErrors: 0, // H.264 decoder errors (the page then starts again at an IDR)
  h264BitrateKbps: 0,
});
// The monitor's states are shown as such only while they keep coming (the service sends one
// per camera frame); after this long without one the page says it has none.
const BLIND_SPOT_STALE_MS = 1000;
const $ = (id) => document.getElementById(id);
const canvas = $('frame');
const ctx = canvas.getContext('2d');
let after = ''; // token of the last frame shown of the current view ('' = none yet)

const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
const nowMs = () => performance.timeOrigin + performance.now();

function quantile(values, q) {
  if (!values.length) return NaN;
  const v = [...values].sort((a, b) => a - b);
  return v[Math.round((v.length - 1) * q)];
}

function setView(v) {
  if (v === mv.view) return;
  mv.view = v;
  after = '';
  mv.latencies = [];
  mv.shownMs = [];
  for (const b of $('views').querySelectorAll('button')) b.setAttribute('aria-pressed', String(b.dataset.view === v));
  history.replaceState(null, '', '#' + encodeURIComponent(v));
}

async function loadViews() {
  for (;;) {
    try {
      const r = await fetch('/api/views', { cache: 'no-store' });
      if (r.ok) {
        const j = await r.json();
        mv.views = j.views;
        if (j.stale_ms) mv.staleMs = j.stale_ms;
        mv.h264BitrateKbps = j.h264_bitrate_kbps || 0;
        break;
      }
      showError(await r.text());
    } catch (e) {
      showError('the server does not answer: ' + e);
    }
    await sleep(1000);
  }
  const nav = $('views');
  const names = ['auto', ...mv.views.map((v) => v.name)];
  names.forEach((name, k) => {
    const b = document.createElement('button');
    b.dataset.view = name;
    const v = mv.views[k - 1];
    const key = k === 0 ? 'a' : k <= 9 ? String(k) : '';
    b.textContent = v && mv.views.some((o) => o.unit !== v.unit) ? `${name} (${v.unit})` : name;
    if (key) {
      const kbd = document.createElement('kbd');
      kbd.textContent = ' ' + key;
      b.append(kbd);
    }
    b.setAttribute('aria-pressed', String(name === mv.view));
    b.addEventListener('click', () => setView(name));
    nav.append(b);
  });
}

// H.264 where the browser decodes it: WebCodecs' VideoDecoder (Chromium has it on localhost and
// HTTPS pages) and support for Constrained Baseline; JPEG otherwise, or when asked for.
async function chooseEncoding() {
  const asked = new URLSearchParams(location.search).get('encoding');
  if (asked === 'jpeg') return useJpeg('JPEG asked for (?encoding=jpeg)');
  if (!mv.h264BitrateKbps) return useJpeg('this server was built without H.264');
  if (typeof VideoDecoder === 'undefined') {
    return useJpeg('this browser has no WebCodecs VideoDecoder here (it needs localhost or HTTPS)');
  }
  try {
    const s = await VideoDecoder.isConfigSupported({ codec: 'avc1.42E01F', optimizeForLatency: true });
    if (!s.supported) return useJpeg('this browser cannot decode H.264');
  } catch (e) {
    return useJpeg('VideoDecoder: ' + e);
  }
  mv.encoding = 'h264';
  mv.fallback = '';
  renderCodec();
}

function useJpeg(why) {
  mv.encoding = 'jpeg';
  mv.fallback = why;
  after = '';
  renderCodec();
}

function renderCodec() {
  $('codec').textContent =
    mv.encoding === 'h264'
      ? `H.264 ${mv.h264BitrateKbps} kbit/s${mv.codec ? ' (' + mv.codec + ')' : ''}`
      : `JPEG (${mv.fallback})`;
}

// One VideoDecoder for the page's H.264 stream, made again on an IDR whose codec or size is new
// (an `auto` switch to a view of another size) or after an error.
const h264 = { decoder: null, codec: '', size: '', pending: null };

// The codec string of an IDR's SPS: avc1.PPCCLL (profile, constraint flags, level).
function codecOf(data) {
  const hex = (b) => b.toString(16).padStart(2, '0');
  for (let i = 0; i + 6 < data.length; i++) {
    if (data[i] === 0 && data[i + 1] === 0 && data[i + 2] === 1 && (data[i + 3] & 0x1f) === 7) {
      return 'avc1.' + hex(data[i + 4]) + hex(data[i + 5]) + hex(data[i + 6]);
    }
  }
  return '';
}

// Decodes one access unit; resolves with its picture (a VideoFrame: the caller closes it).
function decodeH264(meta, data) {
  return new Promise((resolve, reject) => {
    if (meta.keyframe) {
      const codec = codecOf(data);
      const size = `${meta.width}x${meta.height}`;
      if (!h264.decoder || h264.decoder.state === 'closed' || codec !== h264.codec || size !== h264.size) {
        if (h264.decoder && h264.decoder.state !== 'closed') h264.decoder.close();
        h264.decoder = new VideoDecoder({
          output: (frame) => {
            const p = h264.pending;
            h264.pending = null;
            if (p) p.resolve(frame);
            else frame.close();
          },
          error: (e) => {
            mv.decodeErrors += 1;
            h264.decoder = null;
            const p = h264.pending;
            h264.pending = null;
            if (p) p.reject(e);
          },
        });
        // No `description`: the stream is Annex B, its SPS and PPS in band before each IDR.
        h264.decoder.configure({ codec, codedWidth: meta.width, codedHeight: meta.height, optimizeForLatency: true });
        h264.codec = codec;
        h264.size = size;
        mv.codec = codec;
        renderCodec();
      }
    }
    if (!h264.decoder || h264.decoder.state !== 'configured') {
      reject(new Error('no decoder: waiting for an IDR'));
      return;
    }
    h264.pending = { resolve, reject };
    h264.decoder.decode(
      new EncodedVideoChunk({ type: meta.keyframe ? 'key' : 'delta', timestamp: meta.capture_unix_ns / 1000, data }),
    );
  });
}

function showError(text) {
  mv.error = text;
  $('error').textContent = text;
}

function unitOf(view) {
  const v = mv.views.find((x) => x.name === view);
  return v ? v.unit : '';
}

function renderFrameFacts() {
  const m = mv.last;
  if (!m) return;
  $('view-name').textContent = m.view;
  $('reason').textContent = m.reason + (mv.vehicle && mv.vehicle.reason_detail && m.reason === mv.vehicle.reason ? ` (${mv.vehicle.reason_detail})` : '');
  const sig = $('signal');
  if (m.signal === 'live') {
    sig.className = 'live';
    sig.textContent = 'LIVE';
  } else {
    const unit = mv.status && mv.status.units.find((u) => u.name === unitOf(m.view));
    sig.className = 'nosignal';
    sig.textContent = `NO SIGNAL (${m.signal.replace('_', ' ')})` + (unit ? `: ${unit.capture_detail}` : '');
  }
  const t = nowMs();
  mv.shownMs = mv.shownMs.filter((s) => t - s <= 2000);
  $('fps').textContent = (mv.shownMs.length / 2).toFixed(1);
  $('latency').textContent = `${quantile(mv.latencies, 0.5).toFixed(1)} / ${quantile(mv.latencies, 0.99).toFixed(1)} ms`;
}

function renderVehicle() {
  const v = mv.vehicle;
  if (!v) return;
  const lamp = (id, label, state) => {
    const el = $(id);
    el.textContent = `${label}: ${state.replace('_', ' ')}`;
    el.className = 'lamp' + (state === 'on' ? ' on' : '');
  };
  lamp('lamp-left', '◀ left', v.turn_left);
  lamp('lamp-right', 'right ▶', v.turn_right);
  lamp('lamp-hazard', 'hazard', v.hazard);
  lamp('lamp-reverse', 'reverse', v.reverse);
  const can = $('can');
  const silent = v.reason === 'signal_timeout';
  can.textContent = silent ? `CAN silent: ${v.reason_detail}` : `CAN: ${v.can_state || 'none'}`;
  can.className = 'lamp' + (silent ? ' silent' : '');
  renderFrameFacts();
}

// Each side's state in words, coloured; `unavailable` (or no recent status) struck through.
function renderBlindSpot() {
  const b = mv.blindSpot;
  const fresh = b && mv.blindSpotAt !== null && nowMs() - mv.blindSpotAt <= BLIND_SPOT_STALE_MS;
  for (const [side, label] of [['left', '◀ blind spot'], ['right', 'blind spot ▶']]) {
    const s = fresh && b[side] ? b[side] : null;
    const state = s ? s.state : 'unavailable';
    let text = `${label}: ${state.toUpperCase()}`;
    if (!b) text = `${label}: no data yet`;
    else if (!fresh) text = `${label}: NO DATA (monitor silent)`;
    else if (state === 'unavailable' && s.reason) text += ` (${s.reason.replace(/_/g, ' ')})`;
    else if (s.objects.length) {
      const o = s.objects.reduce((a, c) => (c.x_m > a.x_m ? c : a));
      text += ` — ${o.x_m.toFixed(1)} m, ${o.vx_mps >= 0 ? '+' : ''}${o.vx_mps.toFixed(1)} m/s`;
      if (o.ttc_s !== null && o.closing) text += `, ${o.ttc_s.toFixed(1)} s`;
    }
    const el = $(`bsm-${side}`);
    el.textContent = text;
    el.className = `bsm ${state}`;
    el.dataset.state = state;
    if (mv.shownBlindSpot[side] !== state) {
      mv.shownBlindSpot[side] = state;
      mv.blindSpotLog.push({ side, state, at: nowMs() });
      if (mv.blindSpotLog.length > 200) mv.blindSpotLog.shift();
    }
  }
}

// The tracked objects' outlines on the shown view (rectangles the server projected through the
// view's exact inverse), only while the monitor's status is fresh.
function drawOutlines(view) {
  mv.drawnOutlines = [];
  const b = mv.blindSpot;
  if (!b || mv.blindSpotAt === null || nowMs() - mv.blindSpotAt > BLIND_SPOT_STALE_MS) return;
  for (const side of ['left', 'right']) {
    const s = b[side];
    if (!s) continue;
    for (const o of s.objects) {
      const r = o.boxes[view];
      if (!r) continue;
      ctx.lineWidth = Math.max(2, canvas.width / 320);
      ctx.strokeStyle = s.state === 'alert' ? '#f00' : o.in_blind ? '#fc0' : '#0cf';
      ctx.strokeRect(r[0], r[1], r[2] - r[0], r[3] - r[1]);
      mv.drawnOutlines.push({ side, box: r, color: ctx.strokeStyle });
      ctx.fillStyle = ctx.strokeStyle;
      ctx.font = `${Math.max(12, canvas.width / 40)}px system-ui`;
      ctx.fillText(`${o.x_m.toFixed(1)} m`, r[0] + 2, Math.max(12, r[1] - 4));
    }
  }
}

function follow() {
  const es = new EventSource('/api/events');
  es.addEventListener('vehicle', (e) => {
    mv.vehicle = JSON.parse(e.data);
    mv.vehicleLog.push({ ...mv.vehicle, at: nowMs() });
    if (mv.vehicleLog.length > 200) mv.vehicleLog.shift();
    renderVehicle();
  });
  es.addEventListener('blindspot', (e) => {
    mv.blindSpot = JSON.parse(e.data);
    mv.blindSpotAt = nowMs();
    renderBlindSpot();
  });
  es.addEventListener('status', (e) => {
    mv.status = JSON.parse(e.data);
    renderFrameFacts();
  });
  es.onerror = () => showError('the event stream dropped; reconnecting');
  es.onopen = () => showError('');
}

// The STALE mark: on when no new frame came for staleMs, off only when one does (drawFrame).
function setStale(on, why) {
  if (on !== mv.stale) {
    mv.stale = on;
    mv.staleLog.push({ stale: on, at: nowMs() });
    if (mv.staleLog.length > 200) mv.staleLog.shift();
  }
  $('stale').className = on ? 'on' : '';
  if (on) $('stale-why').textContent = why;
}

function watchStale() {
  const t = nowMs();
  if (mv.lastFrameAt === null) {
    setStale(true, 'no frame yet');
  } else if (t - mv.lastFrameAt > mv.staleMs) {
    setStale(true, `no new frame for ${((t - mv.lastFrameAt) / 1000).toFixed(1)} s`);
  }
  if (mv.last) $('age').textContent = `${Math.max(0, t - mv.last.capture_unix_ns / 1e6).toFixed(0)} ms`;
}

// A session issued by the server (POST /api/session); again whenever the server no longer
// knows ours (410: idle too long, or the server restarted).
async function openSession() {
  for (;;) {
    try {
      const r = await fetch('/api/session', { method: 'POST', cache: 'no-store' });
      if (r.status === 201) {
        mv.session = (await r.json()).session;
        after = '';
        return;
      }
      showError(`${r.status}: ${await r.text()}`);
    } catch (e) {
      showError('the server does not answer: ' + e);
    }
    await sleep(1000);
  }
}

async function pump() {
  for (;;) {
    if (!mv.session) await openSession();
    const view = mv.view;
    let r;
    try {
      const enc = mv.encoding === 'h264' ? '&encoding=h264' : '';
      r = await fetch(`/api/frame?session=${mv.session}&view=${encodeURIComponent(view)}&after=${encodeURIComponent(after)}${enc}`, { cache: 'no-store' });
    } catch (e) {
      showError('the server does not answer: ' + e);
      await sleep(500);
      continue;
    }
    if (r.status === 204) continue; // no new frame within the server's wait: ask again
    if (r.status === 410) {
      mv.session = ''; // the server does not know this session (any more): a new one
      continue;
    }
    if (!r.ok) {
      const why = `${r.status}: ${await r.text()}`;
      if (mv.encoding === 'h264' && r.status === 400) {
        useJpeg(`the server refused H.264 for this view: ${why}`);
        continue;
      }
      showError(why);
      await sleep(1000);
      continue;
    }
    const meta = JSON.parse(r.headers.get('X-Mirrorview-Frame'));
    let picture;
    if (meta.encoding === 'h264') {
      try {
        picture = await decodeH264(meta, new Uint8Array(await r.arrayBuffer()));
      } catch (e) {
        showError('H.264: ' + e.message + '; starting again at an IDR');
        after = '';
        continue;
      }
    } else {
      picture = await createImageBitmap(await r.blob());
    }
    if (view !== mv.view) {
      picture.close();
      continue; // the view changed while this frame was on its way
    }
    if (canvas.width !== meta.width || canvas.height !== meta.height) {
      canvas.width = meta.width;
      canvas.height = meta.height;
    }
    ctx.drawImage(picture, 0, 0, meta.width, meta.height);
    picture.close();
    drawOutlines(meta.view);
    const t = nowMs();
    mv.lastFrameAt = t;
    setStale(false, '');
    const prev = mv.last;
    if (!prev || prev.view !== meta.view || prev.reason !== meta.reason || prev.signal !== meta.signal) {
      mv.changes.push({ view: meta.view, reason: meta.reason, signal: meta.signal, sequence: meta.sequence, at: t });
      if (mv.changes.length > 200) mv.changes.shift();
    }
    after = meta.token;
    if (meta.signal === 'live') mv.lastLiveCaptureNs = meta.capture_unix_ns;
    mv.frames += 1;
    mv.last = meta;
    mv.shownMs.push(t);
    mv.latencies.push(t - meta.capture_unix_ns / 1e6);
    if (mv.latencies.length > 600) mv.latencies.shift();
    if (mv.error.startsWith('the server') || mv.error.startsWith('H.264') || /^\d{3}:/.test(mv.error)) showError('');
    renderFrameFacts();
  }
}

// The shown frame as a PNG, with its metadata (tests compare it with a gRPC frame) and the
// outlines drawn on it (side, box, colour: the boxes of the status the frame was drawn with).
mv.snapshot = () => ({ meta: mv.last, outlines: mv.drawnOutlines || [], png: canvas.toDataURL('image/png') });

document.addEventListener('keydown', (e) => {
  if (e.ctrlKey || e.metaKey || e.altKey) return;
  if (e.key === 'a') setView('auto');
  const k = Number(e.key);
  if (k >= 1 && k <= 9 && mv.views[k - 1]) setView(mv.views[k - 1].name);
});

const fromHash = decodeURIComponent(location.hash.slice(1));
if (fromHash) mv.view = fromHash;
setInterval(watchStale, 50);
setInterval(renderBlindSpot, 250);
// A closed or reloaded page gives its session back now rather than after the server's idle time.
addEventListener('pagehide', () => {
  if (mv.session) fetch(`/api/session?session=${mv.session}`, { method: 'DELETE', keepalive: true });
});
loadViews()
  .then(chooseEncoding)
  .then(() => {
    follow();
    pump();
  });
