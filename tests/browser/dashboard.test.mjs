// End-to-end tests of the QA dashboard in a real browser (Debian's chromium through
// playwright-core), against the real binary on a free port with a database seeded through the
// API from `gyrocal simulate`. Run by scripts/browser-tests.sh (GYROCAL_BIN names the binary;
// GYROCAL_BROWSER_DATABASE, when set, a fresh PostgreSQL database to use instead of a SQLite
// file). Screenshots and the certificate PDF go to target/browser/.
import { test, before, after } from "node:test";
import assert from "node:assert/strict";
import { spawn, execFileSync } from "node:child_process";
import { mkdtempSync, mkdirSync, readFileSync, writeFileSync, rmSync } from "node:fs";
import { createHash } from "node:crypto";
import { tmpdir } from "node:os";
import path from "node:path";
import { createRequire } from "node:module";
import { chromium } from "playwright-core";

const require = createRequire(import.meta.url);
const ROOT = path.resolve(import.meta.dirname, "../..");
const BIN = process.env.GYROCAL_BIN || path.join(ROOT, "target/debug/gyrocal");
const CHROMIUM = process.env.CHROMIUM || "/usr/bin/chromium";
const OUT = path.join(ROOT, "target/browser");
const ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
  "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic"];
const SERIAL = "GYRO-0001";

let dir, db, server, base, browser;
const tokens = {};

function gyrocal(args) {
  return execFileSync(BIN, args, { maxBuffer: 64 << 20 });
}

function token(role, name) {
  const extra = role === "device" ? ["--any-serial"] : [];
  const out = gyrocal(["token", "create", "--database", db, "--role", role, "--name", name, ...extra])
    .toString().trim().split("\n");
  return out[out.length - 1].trim();
}

async function api(method, p, tok, body, type = "application/json") {
  const r = await fetch(base + "/api/v1" + p, {
    method,
    headers: { authorization: "Bearer " + tok, ...(body ? { "content-type": type } : {}) },
    body,
  });
  const text = await r.text();
  return { status: r.status, json: text.startsWith("{") || text.startsWith("[") ? JSON.parse(text) : text };
}

async function upload(serial, seed, station, model, extra = []) {
  const csv = gyrocal(["simulate", "--seed", String(seed), "--samples", "100", ...extra]);
  const q = `?station=${station}&operator=op-${station}&model=${model}`;
  const r = await api("POST", `/devices/${serial}/sessions${q}`, tokens.station, csv, "text/csv");
  assert.equal(r.status, 201, `upload ${serial}: ${JSON.stringify(r.json)}`);
  return r.json;
}

before(async () => {
  mkdirSync(OUT, { recursive: true });
  dir = mkdtempSync(path.join(tmpdir(), "gyrocal-browser-"));
  db = process.env.GYROCAL_BROWSER_DATABASE || "sqlite://" + path.join(dir, "gyrocal.db");
  console.log("# database: " + db.split(":")[0]);
  tokens.admin = token("admin", "alice-admin");
  tokens.qa = token("qa", "quentin-qa");
  tokens.station = token("station", "station-a");
  tokens.device = token("device", "provisioning");
  server = spawn(BIN, ["serve", "--listen", "127.0.0.1:0", "--database", db,
    "--signing-key", path.join(dir, "key"), "--log-format", "json"], { stdio: ["ignore", "pipe", "inherit"] });
  base = await new Promise((resolve, reject) => {
    let buf = "";
    server.stdout.on("data", (d) => {
      buf += d;
      for (const line of buf.split("\n")) {
        try {
          const v = JSON.parse(line);
          if (v.message === "gyrocal serving" && v.addr) resolve("http://" + v.addr);
        } catch { /* a partial line */ }
      }
    });
    server.on("exit", (c) => reject(new Error("server exited " + c)));
    setTimeout(() => reject(new Error("server did not start")), 30000);
  });
  const limits = await api("PUT", "/models/MG-300/limits", tokens.admin,
    JSON.stringify({ max_rms_stage2_dps: 10.0, max_abs_bias_dps: 100.0 }));
  assert.equal(limits.status, 200, JSON.stringify(limits.json));
  // The device of the version pages: two sessions, so two versions (v2 active).
  await upload(SERIAL, 1, "ST-A", "MG-300");
  await upload(SERIAL, 2, "ST-A", "MG-300");
  // More devices at two stations, for the control charts (5 points at least for limits).
  for (let i = 0; i < 6; i++) {
    await upload(`GYRO-A${i}`, 10 + i, "ST-A", "MG-300");
    await upload(`GYRO-B${i}`, 30 + i, "ST-B", "MG-300");
  }
  browser = await chromium.launch({ executablePath: CHROMIUM, args: ARGS });
});

after(async () => {
  await browser?.close();
  server?.kill("SIGTERM");
  if (dir) rmSync(dir, { recursive: true, force: true });
});

/// A signed-in page that records console errors, page errors and failed requests; `allowed`
/// lists URL parts whose 4xx answers the test asks for.
async function signedIn(role, { viewport = { width: 1280, height: 900 }, timezoneId } = {}) {
  const context = await browser.newContext({ viewport, timezoneId });
  const page = await context.newPage();
  const problems = [];
  page.allowed = [];
  const allowed = (url) => page.allowed.some((a) => url.includes(a));
  page.on("console", (m) => {
    if (m.type() === "error" && !allowed(m.location().url)) problems.push("console: " + m.text());
  });
  page.on("pageerror", (e) => problems.push("page error: " + e.message));
  page.on("requestfailed", (r) => {
    if (!allowed(r.url())) problems.push("failed: " + r.url() + " " + r.failure()?.errorText);
  });
  page.on("response", (r) => {
    if (r.status() >= 400 && !allowed(r.url())) {
      problems.push(`HTTP ${r.status()} ${r.url()}`);
    }
  });
  page.problems = problems;
  await page.goto(base + "/");
  assert.equal(new URL(page.url()).pathname, "/ui/login");
  await page.getByLabel("API token").fill(tokens[role]);
  await page.getByRole("button", { name: "Sign in" }).click();
  await page.waitForURL(base + "/ui/");
  return page;
}

function clean(page) {
  assert.deepEqual(page.problems, [], "console errors or failed requests");
}

async function chartData(page, id) {
  await page.waitForFunction((i) => document.getElementById(i)?.uplot, id);
  return page.evaluate((i) => document.getElementById(i).uplot.data, id);
}

async function shot(page, name) {
  await page.screenshot({ path: path.join(OUT, name + ".png"), fullPage: true });
}

async function axe(page) {
  // Evaluated through the DevTools protocol, which the page's CSP does not govern.
  await page.evaluate(readFileSync(require.resolve("axe-core/axe.min.js"), "utf8"));
  const result = await page.evaluate(() => globalThis.axe.run({ resultTypes: ["violations"] }));
  const bad = result.violations.filter((v) => v.impact === "serious" || v.impact === "critical");
  assert.deepEqual(bad.map((v) => `${v.id}: ${v.help} (${v.nodes.length})`), [], "axe: " + page.url());
}

test("the session cookie is HttpOnly and SameSite=Strict, and sign-out ends the session", async () => {
  const page = await signedIn("qa");
  const [cookie] = await page.context().cookies();
  assert.equal(cookie.name, "gyrocal_session");
  assert.equal(cookie.httpOnly, true);
  assert.equal(cookie.sameSite, "Strict");
  await page.getByRole("button", { name: "Sign out" }).click();
  await page.waitForURL(base + "/ui/login");
  await page.goto(base + "/ui/");
  assert.equal(new URL(page.url()).pathname, "/ui/login");
  clean(page);
  await page.context().close();
});

test("station and device tokens cannot sign in", async () => {
  for (const role of ["station", "device"]) {
    const context = await browser.newContext();
    const page = await context.newPage();
    await page.goto(base + "/ui/login");
    await page.getByLabel("API token").fill(tokens[role]);
    const [response] = await Promise.all([
      page.waitForResponse((r) => r.url().endsWith("/ui/login") && r.request().method() === "POST"),
      page.getByRole("button", { name: "Sign in" }).click(),
    ]);
    assert.equal(response.status(), 403);
    await page.getByText(`A ${role} token cannot sign in`).waitFor();
    assert.deepEqual(await context.cookies(), []);
    await context.close();
  }
});

test("fleet page lists uploads, yield and the RMS distribution", async () => {
  const page = await signedIn("qa");
  await page.locator("#recent").getByRole("link", { name: SERIAL }).first().waitFor();
  const yieldRows = await page.locator("#yield tbody tr").allInnerTexts();
  assert.ok(yieldRows.some((r) => r.includes("ST-A") && r.includes("8")), yieldRows.join("|"));
  // The histogram counts every version (14 uploads, one version each).
  const data = await chartData(page, "rms-distribution");
  assert.equal(data[1].reduce((a, b) => a + b, 0), 14);
  await axe(page);
  await shot(page, "fleet");
  // Search by prefix, then by the full serial (which opens the device).
  await page.getByLabel("Serial").fill("GYRO-B");
  await page.getByRole("button", { name: "Search" }).click();
  assert.equal(await page.locator("main ul li a").count(), 6);
  await page.getByLabel("Serial").fill(SERIAL);
  await page.getByRole("button", { name: "Search" }).click();
  await page.waitForURL(base + "/ui/devices/" + SERIAL);
  clean(page);
  await page.context().close();
});

test("tablet width: the fleet and version pages do not scroll sideways", async () => {
  const page = await signedIn("qa", { viewport: { width: 1024, height: 768 } });
  for (const p of ["/ui/", `/ui/devices/${SERIAL}/versions/2`]) {
    await page.goto(base + p);
    const width = await page.evaluate(() => document.documentElement.scrollWidth);
    assert.ok(width <= 1024, `${p}: ${width}px wide`);
  }
  await shot(page, "version-tablet");
  clean(page);
  await page.context().close();
});

/// `t` (Unix seconds) as the dashboard's time axis shows it in `timeZone`: YYYY-MM-DD HH:mm:ss.
function localStamp(t, timeZone) {
  const parts = Object.fromEntries(new Intl.DateTimeFormat("en-GB", {
    timeZone, year: "numeric", month: "2-digit", day: "2-digit", hour: "2-digit",
    minute: "2-digit", second: "2-digit", hourCycle: "h23",
  }).formatToParts(new Date(t * 1000)).map((p) => [p.type, p.value]));
  return `${parts.year}-${parts.month}-${parts.day} ${parts.hour}:${parts.minute}:${parts.second}`;
}

/// Moves the cursor of chart `id` onto point `index` and gives the legend's values there.
async function hover(page, id, index) {
  return page.evaluate(([i, k]) => {
    const u = document.getElementById(i).uplot;
    u.setCursor({ left: u.valToPos(u.data[0][k], "x"), top: 10 });
    return [...document.getElementById(i).querySelectorAll(".u-legend .u-series .u-value")]
      .map((e) => e.textContent);
  }, [id, index]);
}

// The browser's time zone is New York's, so a chart that showed UTC (or point numbers) fails.
const ZONE = "America/New_York";

test("station control chart plots what the JSON endpoint gives, against upload time", async () => {
  const page = await signedIn("qa", { timezoneId: ZONE });
  await page.goto(base + "/ui/stations/ST-A");
  const json = await api("GET", "/qa/stations/ST-A/control", tokens.qa);
  assert.equal(json.status, 200);
  assert.equal(json.json.points.length, 8);
  const sfx = json.json.series.find((s) => s.metric === "scale_factor" && s.axis === "x");
  const data = await chartData(page, "control-scale_factor-x");
  assert.deepEqual(data[1], sfx.values);
  // The centre line is the baseline mean.
  assert.ok(Math.abs(data[2][0] - sfx.limits.mean) <= 1e-15 * Math.abs(sfx.limits.mean));
  // x is each point's upload time (the version's creation, in ms), on a uPlot time scale.
  assert.deepEqual(data[0], json.json.points.map((p) => Date.parse(p.created_at) / 1000));
  assert.ok(data[0].every((t, i) => i === 0 || t >= data[0][i - 1]), "oldest first");
  const scale = await page.evaluate(() => document.getElementById("control-scale_factor-x").uplot.scales.x.time);
  assert.equal(scale, true);
  // The baseline period (the first 20 points by default, here all 8) is the shaded band.
  const band = await page.evaluate(() => JSON.parse(
    document.querySelector('script[data-for="control-scale_factor-x"]').textContent).bands);
  assert.deepEqual(band.map((b) => [b.from, b.to]), [[data[0][0], data[0][7]]]);
  // Hover: the legend shows the point's local date and time and its value.
  const [when, value] = await hover(page, "control-scale_factor-x", 3);
  assert.equal(when, localStamp(data[0][3], ZONE));
  assert.equal(value, String(Number(sfx.values[3].toPrecision(7))));
  await page.locator("#drift-status").waitFor();
  await axe(page);
  await shot(page, "station");
  clean(page);
  await page.context().close();
});

test("version page plots errors whose RMS is the stored metric, and shows pass/fail", async () => {
  const page = await signedIn("qa");
  await page.goto(base + `/ui/devices/${SERIAL}/versions/2`);
  const v = (await api("GET", `/devices/${SERIAL}/coefficients/versions/2`, tokens.qa)).json;
  for (const axis of ["x", "y", "z"]) {
    const [rates, raw, stage1, stage2, plus, minus] = await chartData(page, "error-" + axis);
    assert.equal(rates.length, 61); // -300:300:10
    const rms = (xs) => Math.sqrt(xs.reduce((a, b) => a + b * b, 0) / xs.length);
    // The page judges the stored set on the stored steps, as the fit did: the same arithmetic,
    // so equal to rounding (1e-9 relative).
    const close = (a, b) => Math.abs(a - b) <= 1e-9 * Math.abs(b);
    assert.ok(close(rms(stage2), v.rms[axis].rms_stage2_dps), `${axis} stage 2`);
    assert.ok(close(rms(stage1), v.rms[axis].rms_stage1_dps), `${axis} stage 1`);
    assert.ok(close(rms(raw), v.rms[axis].rms_raw_dps), `${axis} raw`);
    assert.ok(plus.every((n, i) => n > 0 && n === -minus[i]), "noise band");
  }
  await page.locator("#verdict").getByText("PASS").waitFor();
  await page.getByRole("link", { name: "signed binary" }).waitFor();
  await axe(page);
  await shot(page, "version");
  // The downloads answer with the version's bytes.
  const json = await page.evaluate(async (u) => (await fetch(u)).json(),
    base + `/ui/devices/${SERIAL}/versions/2/coefficients.json`);
  assert.equal(json.version, 2);
  const head = (u) => page.evaluate(async (u) => {
    const r = await fetch(u);
    return { status: r.status, type: r.headers.get("content-type"),
      disposition: r.headers.get("content-disposition"), bytes: (await r.arrayBuffer()).byteLength };
  }, base + u);
  const signed = await head(`/ui/devices/${SERIAL}/versions/2/coefficients.bin`);
  assert.deepEqual([signed.status, signed.type, signed.disposition],
    [200, "application/octet-stream", `attachment; filename="${SERIAL}-v2.bin"`]);
  assert.ok(signed.bytes > 0);
  const raw = await head(`/ui/devices/${SERIAL}/sessions/${v.session_id}/raw`);
  assert.deepEqual([raw.status, raw.disposition],
    [200, `attachment; filename="${SERIAL}-session-${v.session_id}.csv"`]);
  page.allowed.push("/versions/2/coefficients.txt");
  assert.equal((await head(`/ui/devices/${SERIAL}/versions/2/coefficients.txt`)).status, 404);
  clean(page);
  await page.context().close();
});

/// Draws a copy of chart `id` of the page with `n` points (its series' values repeated, x[i] =
/// from + step * i; `from` null: the chart's first x) as dashboard.js draws the page's own
/// charts. Gives the points drawn, the time from the constructor to the end of the first draw
/// (uPlot draws in a microtask after it) and the legend at the middle point.
async function drawLarge(page, id, n, [from, step]) {
  return page.evaluate(async ([id, n, from, step]) => {
    const c = JSON.parse(document.querySelector(`script[data-for="${id}"]`).textContent);
    const start = from ?? c.x[0];
    const big = { ...c, id: id + "-big", x: Array.from({ length: n }, (_, i) => start + step * i),
      series: c.series.map((s) => ({ ...s, values: Array.from({ length: n }, (_, i) => s.values[i % s.values.length]) })) };
    if (big.bands) big.bands = [{ ...big.bands[0], to: big.x[Math.floor(n / 10)] }];
    const div = document.createElement("div");
    div.id = big.id;
    const data = document.createElement("script");
    data.type = "application/json";
    data.dataset.for = big.id;
    data.textContent = JSON.stringify(big);
    document.querySelector("main").append(div, data);
    const started = performance.now();
    window.gyrocalDraw(div);
    await new Promise((resolve) => setTimeout(resolve, 0));
    const ms = performance.now() - started;
    const u = div.uplot;
    u.setCursor({ left: u.valToPos(u.data[0][n / 2], "x"), top: 10 });
    const legend = [...div.querySelectorAll(".u-legend .u-series .u-value")].map((e) => e.textContent);
    return { columns: u.data.map((col) => col.length), series: u.data.length, ms, legend };
  }, [id, n, from, step]);
}

test("the version and control charts draw 50,000 points", async () => {
  const page = await signedIn("qa", { timezoneId: ZONE });
  const n = 50000;
  // The version page's chart as it is (raw on the left scale, stage 1 and 2 and the noise band
  // on the right one, segment markers), with 50,000 rates.
  await page.goto(base + `/ui/devices/${SERIAL}/versions/2`);
  await chartData(page, "error-x");
  const errors = await drawLarge(page, "error-x", n, [-300, 600 / (n - 1)]);
  assert.equal(errors.series, 6);
  assert.ok(errors.columns.every((len) => len === n), JSON.stringify(errors.columns));
  assert.ok(errors.legend.slice(1).every((v) => v !== "—" && v !== ""), errors.legend.join("|"));
  console.log(`# 50,000-point error chart set up and drawn in ${errors.ms.toFixed(0)} ms`);
  await shot(page, "chart-50k");
  // The control chart as it is (time axis, limits, flags, baseline band), a point a minute.
  await page.goto(base + "/ui/stations/ST-A");
  await chartData(page, "control-scale_factor-x");
  const control = await drawLarge(page, "control-scale_factor-x", n, [null, 60]);
  assert.ok(control.columns.every((len) => len === n), JSON.stringify(control.columns));
  const mid = (await page.evaluate(() => document.getElementById("control-scale_factor-x-big").uplot.data[0][25000]));
  assert.equal(control.legend[0], localStamp(mid, ZONE));
  console.log(`# 50,000-point control chart set up and drawn in ${control.ms.toFixed(0)} ms`);
  await shot(page, "control-50k");
  clean(page);
  await page.context().close();
});

test("compare page judges version 2 on the other session", async () => {
  const page = await signedIn("qa");
  await page.goto(base + `/ui/devices/${SERIAL}/versions/2`);
  await page.getByRole("button", { name: "Compare" }).click();
  await page.waitForURL(/compare\?session=/);
  const data = await chartData(page, "compare-x");
  assert.ok(data[1].some((v) => v !== null) && data[2].some((v) => v !== null));
  await axe(page);
  await shot(page, "compare");
  clean(page);
  await page.context().close();
});

test("certificate shows the key fingerprint and prints on at most two A4 pages", async () => {
  const page = await signedIn("qa");
  await page.goto(base + `/ui/devices/${SERIAL}/versions/2/certificate`);
  const key = await (await fetch(base + "/api/v1/signing-key")).json();
  const digest = createHash("sha256").update(Buffer.from(key.public_key, "hex")).digest("hex");
  const shown = (await page.locator("#fingerprint").innerText()).replaceAll(" ", "");
  assert.equal(shown, digest);
  assert.equal(await page.locator("#cert-serial").innerText(), SERIAL);
  await axe(page);
  await shot(page, "certificate");
  // chromium --headless --print-to-pdf of the page as the browser has it (the CLI carries no
  // session cookie; a <base> makes its assets load from the server).
  const html = (await page.content()).replace("<head>", `<head><base href="${base}/">`);
  const file = path.join(OUT, "certificate.html");
  writeFileSync(file, html);
  const pdf = path.join(OUT, "certificate.pdf");
  execFileSync(CHROMIUM, ["--headless", ...ARGS, "--no-pdf-header-footer",
    `--print-to-pdf=${pdf}`, "file://" + file], { stdio: "ignore" });
  const pages = (readFileSync(pdf, "latin1").match(/\/Type\s*\/Page(?!s)/g) || []).length;
  assert.ok(pages >= 1 && pages <= 2, `${pages} pages`);
  clean(page);
  await page.context().close();
});

test("an admin rolls back to version 1 and a device fetch serves it", async () => {
  const page = await signedIn("admin");
  await page.goto(base + `/ui/devices/${SERIAL}`);
  assert.equal(await page.locator("#active-version").innerText(), "v2");
  await page.getByRole("link", { name: "Roll back to v1" }).click();
  await page.getByRole("heading", { name: /Activate version 1/ }).waitFor();
  await axe(page);
  await shot(page, "confirm");
  await page.getByRole("button", { name: "Yes, activate version 1" }).click();
  await page.waitForURL(/activated=1/);
  assert.equal(await page.locator("#active-version").innerText(), "v1");
  await shot(page, "device-after-rollback");
  const fetched = await api("GET", `/devices/${SERIAL}/coefficients`, tokens.device);
  assert.equal(fetched.status, 200);
  assert.equal(fetched.json.version, 1);
  const audit = (await api("GET", `/devices/${SERIAL}/audit`, tokens.qa)).json;
  assert.equal(audit.at(-1).action, "activate");
  assert.equal(audit.at(-1).actor, "alice-admin");
  clean(page);
  await page.context().close();
});

test("a qa session cannot activate", async () => {
  const page = await signedIn("qa");
  await page.goto(base + `/ui/devices/${SERIAL}`);
  const before = await page.locator("#active-version").innerText();
  assert.equal(await page.getByRole("link", { name: /Activate v|Roll back/ }).count(), 0);
  await axe(page);
  await shot(page, "device-qa");
  const csrf = await page.locator('input[name="csrf"]').first().inputValue();
  page.allowed.push("/activate");
  const confirm = await page.goto(base + `/ui/devices/${SERIAL}/versions/2/activate`);
  assert.equal(confirm.status(), 403);
  // A forged post with the session's own CSRF token is still refused: the role decides.
  const status = await page.evaluate(async ([u, c]) => (await fetch(u, {
    method: "POST", headers: { "content-type": "application/x-www-form-urlencoded" },
    body: "csrf=" + c,
  })).status, [base + `/ui/devices/${SERIAL}/versions/2/activate`, csrf]);
  assert.equal(status, 403);
  await page.goto(base + `/ui/devices/${SERIAL}`);
  assert.equal(await page.locator("#active-version").innerText(), before);
  // Without the session's CSRF token an admin's post is refused too.
  clean(page);
  await page.context().close();
});

test("an activation without the session's CSRF token is refused", async () => {
  const page = await signedIn("admin");
  await page.goto(base + `/ui/devices/${SERIAL}`);
  page.allowed.push("/activate");
  const status = await page.evaluate(async (u) => (await fetch(u, {
    method: "POST", headers: { "content-type": "application/x-www-form-urlencoded" },
    body: "csrf=" + "0".repeat(64),
  })).status, base + `/ui/devices/${SERIAL}/versions/2/activate`);
  assert.equal(status, 403);
  clean(page);
  await page.context().close();
});

// Limits of a model with no versions yet (MG-400), so that the earlier tests' counts hold.
const LIMITED = "MG-400";

test("an admin sets limits on the limits page; the API returns them and a later upload is judged by them", async () => {
  const page = await signedIn("admin");
  // The fleet links each model to its limits.
  await page.getByRole("link", { name: "acceptance limits of MG-300" }).first().click();
  await page.waitForURL(base + "/ui/models/MG-300/limits");
  assert.equal(await page.locator('#current-limits tr[data-limit="max_rms_stage2_dps"] td.num').innerText(), "10");
  await page.goto(base + `/ui/models/${LIMITED}/limits`);
  await page.locator("#no-limits").waitFor();
  await axe(page);
  await shot(page, "limits-none");
  const review = () => page.getByRole("button", { name: "Review the new limits" }).click();
  // A field that is not a number: the form again (400), the error naming the field, nothing
  // written.
  page.allowed.push(`/ui/models/${LIMITED}/limits`);
  await page.getByLabel("Max stage-2 RMS, deg/s").fill("abc");
  const [bad] = await Promise.all([page.waitForResponse((r) => r.request().method() === "POST"), review()]);
  assert.equal(bad.status(), 400);
  const rmsError = await page.locator("#max_rms_stage2_dps-error").innerText();
  assert.match(rmsError, /max_rms_stage2_dps/);
  assert.match(rmsError, /"abc" is not a number/);
  assert.equal(await page.getByLabel("Max stage-2 RMS, deg/s").getAttribute("aria-invalid"), "true");
  await page.locator("#form-errors").getByRole("link").first().waitFor();
  await axe(page);
  await shot(page, "limits-error");
  // Limits that contradict each other: the error names the minimum.
  await page.getByLabel("Max stage-2 RMS, deg/s").fill("0.000001");
  await page.getByLabel("Min scale factor").fill("1.1");
  await page.getByLabel("Max scale factor").fill("0.9");
  const [contradiction] = await Promise.all([page.waitForResponse((r) => r.request().method() === "POST"), review()]);
  assert.equal(contradiction.status(), 400);
  assert.match(await page.locator("#min_scale_factor-error").innerText(), /min_scale_factor 1.1 is larger than max_scale_factor 0.9/);
  assert.equal(await page.locator("#max_rms_stage2_dps-error").count(), 0);
  assert.equal((await api("GET", `/models/${LIMITED}/limits`, tokens.qa)).status, 404, "nothing written");
  // Right ones: the confirmation shows them; nothing is written before it is confirmed.
  await page.getByLabel("Min scale factor").fill("0.9");
  await page.getByLabel("Max scale factor").fill("1.1");
  await review();
  await page.getByRole("heading", { name: `Set these limits for model ${LIMITED}?` }).waitFor();
  assert.equal(await page.locator('#review tr[data-limit="max_rms_stage2_dps"] td').nth(2).innerText(), "0.000001");
  assert.equal((await api("GET", `/models/${LIMITED}/limits`, tokens.qa)).status, 404, "nothing written before the confirmation");
  await axe(page);
  await shot(page, "limits-confirm");
  await page.getByRole("button", { name: `Yes, set these limits for ${LIMITED}` }).click();
  await page.waitForURL(/saved=1/);
  assert.equal(await page.locator('#current-limits tr[data-limit="max_rms_stage2_dps"] td.num').innerText(), "0.000001");
  assert.match(await page.locator("#limits-set").innerText(), /by alice-admin/);
  // The change is in the model's change log, newest first, as the API's history has it.
  assert.equal(await page.locator("#limits-changes tbody tr").count(), 1);
  assert.match(await page.locator("#limits-changes tbody tr").first().innerText(), /alice-admin/);
  const history = await api("GET", `/models/${LIMITED}/limits/history`, tokens.qa);
  assert.equal(history.status, 200);
  assert.equal(history.json.length, 1);
  await axe(page);
  await shot(page, "limits-saved");
  // The API returns what the page set.
  const got = await api("GET", `/models/${LIMITED}/limits`, tokens.qa);
  assert.equal(got.status, 200);
  assert.deepEqual(got.json.limits, { max_rms_stage2_dps: 1e-6, max_abs_bias_dps: null,
    min_scale_factor: 0.9, max_scale_factor: 1.1, max_nonlinearity_ppm: null, min_reduction_pct: null });
  assert.equal(got.json.updated_by, "alice-admin");
  // A later upload of the model is judged by them: MG-400 has no other limits, and a simulated
  // session's stage-2 RMS (about 0.009 deg/s) is far above 1e-6 while its scale factors are
  // within 0.9..1.1.
  const judged = await upload("GYRO-L0", 70, "ST-C", LIMITED);
  assert.equal(judged.acceptance.passed, false);
  assert.equal(judged.status, "rejected");
  assert.ok(judged.acceptance.reasons.length > 0);
  assert.ok(judged.acceptance.reasons.every((r) => r.includes("(max_rms_stage2_dps)")), judged.acceptance.reasons.join("|"));
  clean(page);
  await page.context().close();
});

test("a rejected version: a Rejection report, reasons first, REJECTED on screen and in print, and an unsigned binary", async () => {
  // GYRO-L0's only version, rejected by the limits the test above set.
  const page = await signedIn("admin");
  await page.goto(base + "/ui/devices/GYRO-L0/versions/1");
  await page.locator("#rejected-banner").waitFor();
  assert.equal(await page.getByRole("link", { name: "signed binary", exact: true }).count(), 0);
  const bin = await page.evaluate(async (u) => {
    const r = await fetch(u);
    const bytes = new Uint8Array(await r.arrayBuffer());
    return { status: r.status, disposition: r.headers.get("content-disposition"),
      zeroed: bytes.slice(-64).every((b) => b === 0), magic: String.fromCharCode(...bytes.slice(0, 4)) };
  }, base + "/ui/devices/GYRO-L0/versions/1/coefficients.bin");
  assert.deepEqual(bin, { status: 200, disposition: 'attachment; filename="GYRO-L0-v1-REJECTED-unsigned.bin"',
    zeroed: true, magic: "GYRO" });
  await page.getByRole("link", { name: "Rejection report" }).click();
  await page.getByRole("heading", { name: "Rejection report" }).waitFor();
  assert.equal(await page.getByText("Calibration certificate").count(), 0);
  assert.equal(await page.getByText(/Devices receive/).count(), 0);
  // The reasons come before everything else of the version.
  const first = await page.evaluate(() => {
    const reasons = document.getElementById("reasons");
    const serial = document.getElementById("cert-serial");
    return Boolean(reasons.compareDocumentPosition(serial) & Node.DOCUMENT_POSITION_FOLLOWING);
  });
  assert.ok(first, "the reasons first");
  assert.match(await page.locator("#reasons").innerText(), /max_rms_stage2_dps/);
  const watermark = () => page.evaluate(() => {
    const w = document.querySelector(".watermark");
    const style = getComputedStyle(w);
    const mark = getComputedStyle(w, "::before");
    return { display: style.display, position: style.position, content: mark.content,
      visible: mark.color !== "rgba(0, 0, 0, 0)" && Number(mark.fontSize.replace("px", "")) >= 100 };
  });
  assert.deepEqual(await watermark(), { display: "flex", position: "fixed", content: '"REJECTED"', visible: true });
  await axe(page);
  await shot(page, "rejection-report");
  // In print: the watermark stays (fixed: on every page), the navigation goes.
  await page.emulateMedia({ media: "print" });
  assert.deepEqual(await watermark(), { display: "flex", position: "fixed", content: '"REJECTED"', visible: true });
  assert.equal(await page.locator("header.top").isVisible(), false);
  const pdf = path.join(OUT, "rejection-report.pdf");
  await page.pdf({ path: pdf, format: "A4" });
  const pages = (readFileSync(pdf, "latin1").match(/\/Type\s*\/Page(?!s)/g) || []).length;
  assert.ok(pages >= 1 && pages <= 2, `${pages} pages`);
  await page.emulateMedia({ media: "screen" });
  clean(page);
  await page.context().close();
});

test("Swagger UI at /docs renders under its Content-Security-Policy with no violation", async () => {
  const context = await browser.newContext();
  const page = await context.newPage();
  const problems = [];
  page.on("console", (m) => { if (m.type() === "error") problems.push("console: " + m.text()); });
  page.on("pageerror", (e) => problems.push("page error: " + e.message));
  page.on("requestfailed", (r) => problems.push("failed: " + r.url()));
  // Injected through the DevTools protocol, which the page's CSP does not govern.
  await page.addInitScript(() => {
    window.__violations = [];
    document.addEventListener("securitypolicyviolation", (e) =>
      window.__violations.push(`${e.violatedDirective} ${e.blockedURI}`));
  });
  const response = await page.goto(base + "/docs/");
  const csp = response.headers()["content-security-policy"];
  assert.match(csp, /script-src 'self'/);
  assert.match(csp, /frame-ancestors 'none'/);
  await page.locator(".swagger-ui .info .title").getByText("gyrocal").waitFor();
  // Every operation of the spec is drawn.
  const spec = await (await fetch(base + "/api/v1/openapi.json")).json();
  const operations = Object.values(spec.paths).reduce((n, item) => n + Object.keys(item).length, 0);
  await page.waitForFunction((n) => document.querySelectorAll(".opblock").length === n, operations);
  // Open one and read its description, signing statement included.
  await page.locator("#operations-coefficients-active .opblock-summary").first().click();
  await page.locator("#operations-coefficients-active").getByText(/Signing: signed/).waitFor();
  await shot(page, "docs");
  assert.deepEqual(await page.evaluate(() => window.__violations), [], "CSP violations");
  assert.deepEqual(problems, [], "console errors or failed requests");
  await context.close();
});

test("a qa session sees the limits but no form, and its forged post is refused", async () => {
  const page = await signedIn("qa");
  await page.goto(base + `/ui/models/${LIMITED}/limits`);
  assert.equal(await page.locator('#current-limits tr[data-limit="max_rms_stage2_dps"] td.num').innerText(), "0.000001");
  assert.equal(await page.locator("form.limits").count(), 0);
  assert.equal(await page.getByRole("button", { name: /Review|set these limits/ }).count(), 0);
  assert.equal(await page.getByRole("textbox", { name: /scale factor/ }).count(), 0);
  await axe(page);
  await shot(page, "limits-qa");
  // A post with the session's own CSRF token, confirmed, is refused for the role (403).
  const csrf = await page.locator('input[name="csrf"]').first().inputValue();
  page.allowed.push(`/ui/models/${LIMITED}/limits`);
  const post = (body) => page.evaluate(async ([u, b]) => (await fetch(u, {
    method: "POST", headers: { "content-type": "application/x-www-form-urlencoded" }, body: b,
  })).status, [base + `/ui/models/${LIMITED}/limits`, body]);
  assert.equal(await post(`csrf=${csrf}&confirm=yes&max_rms_stage2_dps=5`), 403);
  const after = await api("GET", `/models/${LIMITED}/limits`, tokens.qa);
  assert.equal(after.json.limits.max_rms_stage2_dps, 1e-6);
  clean(page);
  await page.context().close();
});

test("a limits post without the session's CSRF token is refused, even for an admin", async () => {
  const page = await signedIn("admin");
  await page.goto(base + `/ui/models/${LIMITED}/limits`);
  page.allowed.push(`/ui/models/${LIMITED}/limits`);
  const status = await page.evaluate(async (u) => (await fetch(u, {
    method: "POST", headers: { "content-type": "application/x-www-form-urlencoded" },
    body: "csrf=" + "0".repeat(64) + "&confirm=yes&max_rms_stage2_dps=5",
  })).status, base + `/ui/models/${LIMITED}/limits`);
  assert.equal(status, 403);
  assert.equal((await api("GET", `/models/${LIMITED}/limits`, tokens.qa)).json.limits.max_rms_stage2_dps, 1e-6);
  clean(page);
  await page.context().close();
});
