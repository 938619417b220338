#!/usr/bin/env python3
"""Checks a uvtrack report.html in headless Chromium, opened from disk (file://).

    python tools/report_browser.py OUT/report.html [--screenshot PNG] [--frames N]

Needs Playwright's Python package and Pillow (pip install playwright pillow) and a
system Chromium (Debian's `chromium`; Playwright's own browser download is not used:
--chromium or $CHROMIUM names it, default /usr/bin/chromium). WebGL runs in software
(SwiftShader).

Checks, each printed as PASS/FAIL with its figures:
  - the page loads with no console error and no uncaught exception;
  - every <img> loads (complete, natural width > 0);
  - every request stays on file:// (Playwright's request events and the page's resource
    timing list; no http(s), data or blob request);
  - the 3D view starts (three.js loaded, WebGL context made);
  - each 3D canvas renders non-blank pixels: in an element screenshot at least 5 % of the
    pixels differ from the background and there are at least 32 distinct colours;
  - the player's canvas shows confidence colours (green-dominant pixels);
  - the slider changes the frame: ArrowRight on it moves the label and the player to the
    next scan, and its screenshot changes;
  - the toggles work: colour by error (where there is a truth) and the scan overlaid or
    hidden change the picture; unticking the registered mesh removes its colours and
    leaves the grey scan.
With --screenshot, the player section is saved there as PNG (frame 1, confidence colours,
scan beside).

Exit status: 0 all checks passed, 1 a check failed, 77 Playwright, Pillow or Chromium
missing (the caller skips), 2 usage. The last line of stdout is a JSON summary.
"""

import argparse
import io
import json
import os
import pathlib
import shutil
import sys
import time

SKIP = 77
BACKGROUND = (0x2B, 0x2F, 0x36)
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-default-apps",
    "--disable-extensions",
]


def find_chromium(arg):
    for c in [arg, os.environ.get("CHROMIUM"), "/usr/bin/chromium"]:
        if c and os.path.isfile(c) and os.access(c, os.X_OK):
            return c
    for name in ["chromium", "chromium-browser"]:
        p = shutil.which(name)
        if p:
            return p
    return None


def _count(mask):
    """Pixels of a mode-L mask that are 255."""
    return mask.histogram()[255]


def stats(png):
    """Pixel statistics of a PNG screenshot (Pillow's C routines: a few ms a picture)."""
    from PIL import Image, ImageChops

    im = Image.open(io.BytesIO(png)).convert("RGB")
    n = im.size[0] * im.size[1]
    r, g, b = ImageChops.difference(im, Image.new("RGB", im.size, BACKGROUND)).split()
    far = ImageChops.lighter(ImageChops.lighter(r, g), b).point(lambda v: 255 if v > 24 else 0)
    r, g, b = im.split()

    def ahead(x, y):
        return ImageChops.subtract(x, y).point(lambda v: 255 if v > 30 else 0)

    green = ImageChops.darker(ahead(g, r), ahead(g, b))
    distinct = im.point(lambda v: v >> 2).getcolors(maxcolors=1 << 18)
    return {
        "size": list(im.size),
        "non_background": round(_count(far) / n, 4),
        "green": round(_count(green) / n, 4),
        "distinct_colours": len(distinct),
    }


def changed(a, b):
    """Share of pixels that differ by more than 16 in some channel between two screenshots."""
    from PIL import Image, ImageChops

    ia = Image.open(io.BytesIO(a)).convert("RGB")
    ib = Image.open(io.BytesIO(b)).convert("RGB")
    if ia.size != ib.size:
        return 1.0
    r, g, b = ImageChops.difference(ia, ib).split()
    d = ImageChops.lighter(ImageChops.lighter(r, g), b).point(lambda v: 255 if v > 16 else 0)
    return round(_count(d) / (ia.size[0] * ia.size[1]), 4)


class Checks:
    def __init__(self):
        self.results = []

    def check(self, name, ok, **figures):
        self.results.append({"check": name, "ok": bool(ok), **figures})
        extra = " ".join(f"{k}={json.dumps(v)}" for k, v in figures.items())
        print(f"{'PASS' if ok else 'FAIL'} {name} {extra}", flush=True)
        return ok


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("html", type=pathlib.Path)
    ap.add_argument("--screenshot", type=pathlib.Path)
    ap.add_argument("--frames", type=int, help="expected number of frames in the player")
    ap.add_argument("--chromium")
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds per wait")
    ap.add_argument(
        "--page-only",
        action="store_true",
        help="only the page-wide checks (start, images, requests, console), not the canvases",
    )
    a = ap.parse_args()
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        print("skip: Playwright is not installed (pip install playwright)")
        return SKIP
    try:
        import PIL  # noqa: F401
    except ImportError:
        print("skip: Pillow is not installed (pip install pillow)")
        return SKIP
    chromium = find_chromium(a.chromium)
    if chromium is None:
        print("skip: no Chromium (apt-get install chromium, or set CHROMIUM)")
        return SKIP
    if not a.html.is_file():
        print(f"{a.html}: no such file")
        return 2
    url = a.html.resolve().as_uri()
    ms = int(a.timeout * 1000)
    c = Checks()
    t = {}
    t0 = time.time()
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_FLAGS)
        t["launch_s"] = round(time.time() - t0, 2)
        page = browser.new_page(viewport={"width": 1280, "height": 900}, device_scale_factor=1)
        errors, requests, failures = [], [], []
        page.on(
            "console",
            lambda m: errors.append(f"console.{m.type}: {m.text}") if m.type == "error" else None,
        )
        page.on("pageerror", lambda e: errors.append(f"uncaught: {e}"))
        page.on("request", lambda r: requests.append(r.url))
        page.on("requestfailed", lambda r: failures.append(f"{r.url}: {r.failure}"))
        t1 = time.time()
        page.goto(url, wait_until="load", timeout=ms)
        page.wait_for_function(
            "['ready', 'failed', 'no-webgl'].includes(document.body.dataset.v3d)", timeout=ms
        )
        t["load_s"] = round(time.time() - t1, 2)
        state = page.evaluate("document.body.dataset.v3d")
        c.check("3D view starts (three.js, WebGL)", state == "ready", state=state)

        imgs = page.evaluate(
            "Array.from(document.images).map(i => [i.getAttribute('src'), i.complete, i.naturalWidth])"
        )
        bad = [s for s, done, w in imgs if not (done and w > 0)]
        c.check("every image loads", not bad, images=len(imgs), broken=bad[:5])

        if a.page_only:
            page_checks(c, page, requests, failures, errors)
            browser.close()
            return summary(c, chromium, t, t0)
        names = page.evaluate(
            "JSON.parse(document.getElementById('v3d-data').textContent).frames.map(f => f.name)"
        )
        if a.frames is not None:
            c.check("player frames", len(names) == a.frames, frames=len(names), expected=a.frames)

        # every 3D canvas, brought on screen, renders something
        t2 = time.time()
        canvases = page.locator("canvas.v3d")
        n = canvases.count()
        shots = {}
        for i in range(n):
            cv = canvases.nth(i)
            cv.scroll_into_view_if_needed()
            key = cv.get_attribute("data-frame-index")
            try:
                page.wait_for_function(
                    "c => ['rendered', 'failed'].includes(c.dataset.state)",
                    arg=cv.element_handle(),
                    timeout=ms,
                )
            except Exception as e:  # a timeout is a failed check, not a crash
                c.check(f"canvas {key} renders", False, error=str(e).split("\n")[0])
                continue
            st = stats(cv.screenshot())
            shots[key] = st
            ok = (
                cv.get_attribute("data-state") == "rendered"
                and st["non_background"] >= 0.05
                and st["distinct_colours"] >= 32
            )
            c.check(
                f"canvas {key} renders non-blank pixels ({cv.get_attribute('data-frame')})",
                ok,
                **st,
            )
        t["canvases_s"] = round(time.time() - t2, 2)
        c.check("one 3D canvas per frame and the player", n == len(names) + 1, canvases=n)
        if "player" in shots:
            c.check(
                "player shows confidence colours",
                shots["player"]["green"] >= 0.01,
                green=shots["player"]["green"],
            )

        player = page.locator("#v3d-main")
        player.scroll_into_view_if_needed()

        def rendered_after(count):
            page.wait_for_function(
                "n => { const c = document.getElementById('v3d-main');"
                " return c.dataset.state === 'rendered' && Number(c.dataset.renders) > n; }",
                arg=count,
                timeout=ms,
            )

        def renders():
            return int(player.get_attribute("data-renders") or "0")

        # the slider changes the frame
        t3 = time.time()
        before = player.screenshot()
        frame0 = player.get_attribute("data-frame")
        if len(names) >= 2:
            r = renders()
            page.locator("#v3d-frame").focus()
            page.keyboard.press("ArrowRight")
            rendered_after(r)
            page.wait_for_function(
                "name => document.getElementById('v3d-main').dataset.frame === name",
                arg=names[1],
                timeout=ms,
            )
            after = player.screenshot()
            label = page.locator("#v3d-frame-name").inner_text()
            diff = changed(before, after)
            c.check(
                "slider changes the frame",
                frame0 == names[0]
                and player.get_attribute("data-frame") == names[1]
                and label == names[1]
                and diff >= 0.01,
                before=frame0,
                after=player.get_attribute("data-frame"),
                label=label,
                pixels_changed=diff,
            )
            page.locator("#v3d-frame").press("Home")
            page.wait_for_function(
                "name => document.getElementById('v3d-main').dataset.frame === name",
                arg=names[0],
                timeout=ms,
            )
        else:
            c.check("slider changes the frame", False, reason="fewer than two frames")
        t["slider_s"] = round(time.time() - t3, 2)

        # the toggles change the picture
        base = player.screenshot()
        options = page.eval_on_selector_all("#v3d-colour option", "os => os.map(o => o.value)")
        if "error" in options:
            r = renders()
            page.select_option("#v3d-colour", "error")
            rendered_after(r)
            diff = changed(base, player.screenshot())
            c.check("colour by error changes the picture", diff >= 0.01, pixels_changed=diff)
            r = renders()
            page.select_option("#v3d-colour", options[0])
            rendered_after(r)
        r = renders()
        page.locator("#v3d-show-registered").uncheck()
        rendered_after(r)
        sb, sh = stats(base), stats(player.screenshot())
        c.check(
            "unticking the registered mesh leaves the scan alone",
            sh["green"] < 0.1 * sb["green"] and sh["non_background"] >= 0.02,
            green_before=sb["green"],
            green_after=sh["green"],
            non_background_after=sh["non_background"],
        )
        r = renders()
        page.locator("#v3d-show-registered").check()
        rendered_after(r)
        for mode in ["overlay", "off"]:
            r = renders()
            page.select_option("#v3d-scan", mode)
            rendered_after(r)
            diff = changed(base, player.screenshot())
            c.check(f"scan {mode} changes the picture", diff >= 0.01, pixels_changed=diff)
        r = renders()
        page.select_option("#v3d-scan", "beside")
        rendered_after(r)
        if a.screenshot:
            a.screenshot.parent.mkdir(parents=True, exist_ok=True)
            page.locator("#view3d").screenshot(path=str(a.screenshot))

        page_checks(c, page, requests, failures, errors)
        browser.close()
    return summary(c, chromium, t, t0)


def page_checks(c, page, requests, failures, errors):
    """The checks over everything the page did: its requests and its console."""
    resources = page.evaluate("performance.getEntriesByType('resource').map(e => e.name)")
    outside = [u for u in requests + resources if not u.startswith("file://")]
    c.check(
        "no request leaves file://",
        not outside and len(requests) > 0 and not failures,
        requests=len(requests),
        resources=len(resources),
        outside=outside[:5],
        failed=failures[:5],
    )
    c.check("no console errors", not errors, errors=errors[:10])


def summary(c, chromium, t, t0):
    t["total_s"] = round(time.time() - t0, 2)
    failed = [r["check"] for r in c.results if not r["ok"]]
    print(
        json.dumps(
            {
                "chromium": chromium,
                "checks": len(c.results),
                "failed": failed,
                "timings": t,
                "results": c.results,
            }
        )
    )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
