"""PNGs of a recording without a display: a headless viewer (Mesa's software Vulkan, Debian
`mesa-vulkan-drivers`) on 127.0.0.1 opens the .rrd and saves a screenshot of the whole window and
of each view of the default blueprint (`rerun.experimental.ViewerClient`)."""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

from proto import runtime
from scenarios.rerun.paths import TICK
from scenarios.rerun.viewer import start_viewer, stop_process_group


def vulkan_driver_missing() -> str | None:
    """Why a headless viewer cannot render here, or None. It renders through Vulkan; with no GPU
    that is Mesa's software rasterizer (Debian mesa-vulkan-drivers: lavapipe, lvp_icd.*.json)."""
    dirs = [Path(d) for d in os.environ.get("VK_ICD_FILENAMES", "").split(":") if d]
    icds = [p for p in dirs if p.exists()]
    for d in (Path("/usr/share/vulkan/icd.d"), Path("/etc/vulkan/icd.d")):
        if d.is_dir():
            icds += list(d.glob("*.json"))
    if not icds:
        return "no Vulkan driver (install Debian's mesa-vulkan-drivers for software rendering)"
    return None


def view_png(png: Path, view_name: str) -> Path:
    """OUT.png + "SNR per AP (dB)" -> OUT.snr_per_ap_db.png."""
    slug = re.sub(r"[^a-z0-9]+", "_", view_name.lower()).strip("_")
    return Path(png).with_name(f"{Path(png).stem}.{slug}.png")


def render_recording(
    rrd: Path,
    png: Path,
    *,
    tick: int | None = None,
    views: tuple[str, ...] | str = (),
    port: int | None = None,
    size: str = "1600x1000",
    timeout_s: float = 60.0,
) -> dict[str, Path]:
    """Render an .rrd with a headless viewer (127.0.0.1 only) into `png`, and each named view of the
    default blueprint into `<png stem>.<view>.png` (`views="all"`: every view on screen; see `view_png` for the names). Returns
    {"": png, view name: path}. The viewer
    (the real binary, in its own process group) is always killed and reaped."""
    from rerun.experimental import ViewerClient

    reason = vulkan_driver_missing()
    if reason:
        raise RuntimeError(f"cannot render {rrd}: {reason}")
    port = port or runtime.free_tcp_port()
    proc = start_viewer(port, headless=True, extra=("--window-size", size))
    try:
        deadline = time.monotonic() + timeout_s
        client = None
        while client is None:
            if proc.poll() is not None:
                raise RuntimeError(f"the headless viewer exited with {proc.returncode} before answering")
            try:
                client = ViewerClient(f"rerun+http://127.0.0.1:{port}/proxy")
                client.get_state()
            except Exception:  # noqa: BLE001 - not listening yet
                client = None
                if time.monotonic() > deadline:
                    raise TimeoutError(
                        f"headless viewer on port {port} did not answer in {timeout_s} s"
                    ) from None
                time.sleep(0.2)
        client.open(str(Path(rrd).resolve()))
        state = client.get_state()
        while state.loading or not state.views:
            if time.monotonic() > deadline:
                raise TimeoutError(f"{rrd} still loading after {timeout_s} s: {state.loading}")
            time.sleep(0.2)
            state = client.get_state()
        if tick is not None:
            client.set_time(TICK, sequence=tick, play_state="paused")
        time.sleep(1.0)  # chunks arrive on demand after the index; let a few frames paint
        png = Path(png)
        png.parent.mkdir(parents=True, exist_ok=True)
        client.save_screenshot(str(png.resolve()))
        out = {"": png}
        by_name = {v.name: v.view_id for v in state.views}
        for name in sorted(by_name) if views == "all" else views:
            if name not in by_name:
                raise KeyError(f"no view named {name!r} in the blueprint; views: {sorted(by_name)}")
            path = view_png(png, name)
            try:
                client.save_screenshot(str(path.resolve()), view_id=by_name[name])
            except ConnectionError as exc:
                # A view behind an inactive tab is not on screen: it cannot be captured.
                if views == "all" and "not found" in str(exc).lower():
                    continue
                raise
            out[name] = path
        return out
    finally:
        stop_process_group(proc)
