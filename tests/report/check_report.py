#!/usr/bin/env python3
"""Check the demo's report in a real browser (headless Chromium) and on disk.

    python3 tests/report/check_report.py flexlab-demo/report.html \
        [--chromium /usr/bin/chromium] [--screenshot shot.png] [--window-size 1280,2400]

Fails (exit 1, naming what) when:
  - the page renders blank: the screenshot Chromium takes of it is one colour;
  - Chromium's DOM of the page lacks the report's heading or has fewer images than the file;
  - an <img src> does not name an existing file, or that file is not a PNG that decodes
    (signature, chunk CRCs, IHDR, zlib stream of the size IHDR implies);
  - an <a href> to a local file does not name an existing file, or an #anchor names no id.
Links to other sites (http:, https:, mailto:) are not followed.

Only the Python standard library: the PNGs are decoded here (no Pillow needed). Exit 2 on
bad usage or when Chromium cannot run.
"""

import argparse
import html.parser
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import urllib.parse
import zlib

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}


class PngError(Exception):
    pass


def read_png(path):
    """(width, height, colour type, bit depth, bytes per pixel, raw filtered scanlines)."""
    with open(path, "rb") as f:
        data = f.read()
    if not data.startswith(PNG_SIGNATURE):
        raise PngError("not a PNG (bad signature)")
    pos, ihdr, idat, ended = 8, None, [], False
    while pos < len(data):
        if pos + 8 > len(data):
            raise PngError("truncated chunk header")
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        body = data[pos + 8 : pos + 8 + length]
        if len(body) != length or pos + 12 + length > len(data):
            raise PngError(f"truncated {kind!r} chunk")
        (crc,) = struct.unpack(">I", data[pos + 8 + length : pos + 12 + length])
        if zlib.crc32(kind + body) & 0xFFFFFFFF != crc:
            raise PngError(f"bad CRC in {kind!r} chunk")
        if kind == b"IHDR":
            ihdr = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            ended = True
            break
        pos += 12 + length
    if ihdr is None or not idat or not ended:
        raise PngError("missing IHDR, IDAT or IEND")
    width, height, depth, ctype, _, _, interlace = ihdr
    if width == 0 or height == 0 or ctype not in CHANNELS:
        raise PngError(f"bad IHDR {ihdr}")
    try:
        raw = zlib.decompress(b"".join(idat))
    except zlib.error as e:
        raise PngError(f"image data does not inflate: {e}") from e
    bits = CHANNELS[ctype] * depth
    row = (width * bits + 7) // 8
    if interlace == 0 and len(raw) != height * (row + 1):
        raise PngError(f"{len(raw)} bytes of image data, IHDR implies {height * (row + 1)}")
    return width, height, ctype, depth, max(1, bits // 8), row, raw


def one_colour(path):
    """Whether every pixel of the (8-bit, non-interlaced) PNG has the same value. Stops at
    the first row that shows a second colour."""
    width, height, ctype, depth, bpp, row, raw = read_png(path)
    if depth != 8:
        raise PngError(f"bit depth {depth}: only 8 is checked")
    prev = bytearray(row)
    first = None
    for y in range(height):
        start = y * (row + 1)
        ftype = raw[start]
        line = bytearray(raw[start + 1 : start + 1 + row])
        if ftype == 1:
            for i in range(bpp, row):
                line[i] = (line[i] + line[i - bpp]) & 0xFF
        elif ftype == 2:
            for i in range(row):
                line[i] = (line[i] + prev[i]) & 0xFF
        elif ftype == 3:
            for i in range(row):
                left = line[i - bpp] if i >= bpp else 0
                line[i] = (line[i] + ((left + prev[i]) >> 1)) & 0xFF
        elif ftype == 4:
            for i in range(row):
                a = line[i - bpp] if i >= bpp else 0
                b = prev[i]
                c = prev[i - bpp] if i >= bpp else 0
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                pred = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                line[i] = (line[i] + pred) & 0xFF
        elif ftype != 0:
            raise PngError(f"bad filter type {ftype} in row {y}")
        if first is None:
            first = bytes(line[:bpp])
        if line != first * width:
            return False
        prev = line
    return True


class Links(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.images, self.links, self.ids = [], [], set()

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a:
            self.ids.add(a["id"])
        if tag == "img":
            self.images.append(a.get("src") or "")
        elif tag == "a" and "href" in a:
            self.links.append(a["href"] or "")


def local_target(base, ref):
    """The file a relative reference names, or None for another site."""
    u = urllib.parse.urlsplit(ref)
    if u.scheme in ("http", "https", "mailto"):
        return None
    if u.scheme == "file":
        return urllib.parse.unquote(u.path)
    return os.path.normpath(os.path.join(base, urllib.parse.unquote(u.path)))


def check_files(page):
    problems = []
    base = os.path.dirname(os.path.abspath(page))
    with open(page, encoding="utf-8") as f:
        text = f.read()
    p = Links()
    p.feed(text)
    if not p.images:
        problems.append("the page has no <img>")
    for src in p.images:
        target = local_target(base, src)
        if target is None:
            problems.append(f"<img src={src!r}> is not a local file")
        elif not os.path.isfile(target):
            problems.append(f"<img src={src!r}>: no such file {target}")
        else:
            try:
                read_png(target)
            except (PngError, OSError) as e:
                problems.append(f"<img src={src!r}>: {e}")
    for href in p.links:
        if href.startswith("#"):
            if href[1:] not in p.ids:
                problems.append(f"<a href={href!r}>: no element with that id")
            continue
        target = local_target(base, href)
        if target is not None and not os.path.exists(target):
            problems.append(f"<a href={href!r}>: no such file {target}")
    return problems, p, text


def chromium_command(chromium, profile, extra):
    return [
        chromium,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--hide-scrollbars",
        f"--user-data-dir={profile}",
    ] + extra


def run(cmd, timeout=180):
    return subprocess.run(cmd, capture_output=True, timeout=timeout, check=False)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("page")
    ap.add_argument("--chromium", default=os.environ.get("FLEXLAB_CHROMIUM", "chromium"))
    ap.add_argument("--screenshot", help="keep the screenshot here")
    ap.add_argument("--window-size", default="1280,2400")
    args = ap.parse_args()
    if not os.path.isfile(args.page):
        print(f"check_report: no such page {args.page}", file=sys.stderr)
        return 2
    chromium = shutil.which(args.chromium) or (
        args.chromium if os.path.isfile(args.chromium) else None
    )
    if chromium is None:
        print(f"check_report: Chromium not found ({args.chromium})", file=sys.stderr)
        return 2

    problems, parsed, text = check_files(args.page)
    url = "file://" + urllib.parse.quote(os.path.abspath(args.page))
    with tempfile.TemporaryDirectory(prefix="flexlab-chromium-") as tmp:
        shot = os.path.abspath(args.screenshot) if args.screenshot else os.path.join(tmp, "shot.png")
        if os.path.exists(shot):
            os.remove(shot)
        r = run(
            chromium_command(
                chromium,
                os.path.join(tmp, "profile-shot"),
                [f"--screenshot={shot}", f"--window-size={args.window_size}", url],
            )
        )
        if not os.path.isfile(shot):
            print(
                f"check_report: Chromium wrote no screenshot (exit {r.returncode}):\n"
                + r.stderr.decode(errors="replace")[-2000:],
                file=sys.stderr,
            )
            return 2
        try:
            if one_colour(shot):
                problems.append(f"the rendered page is blank (screenshot {shot} is one colour)")
        except (PngError, OSError) as e:
            problems.append(f"the screenshot does not decode: {e}")
        r = run(chromium_command(chromium, os.path.join(tmp, "profile-dom"), ["--dump-dom", url]))
        dom = r.stdout.decode(errors="replace")
        if "flexlab demo report" not in dom:
            problems.append(f"Chromium's DOM lacks the report's heading (exit {r.returncode})")
        if dom.count("<img") < len(parsed.images):
            problems.append(
                f"Chromium's DOM has {dom.count('<img')} images, the page {len(parsed.images)}"
            )
    if problems:
        for p in problems:
            print(f"check_report: {args.page}: {p}", file=sys.stderr)
        return 1
    print(
        f"report: ok, {args.page} renders (screenshot not blank), {len(parsed.images)} images "
        f"decode, {len(parsed.links)} links resolve"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
