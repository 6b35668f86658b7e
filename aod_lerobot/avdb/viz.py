"""Pictures of a scan: the top-down map and a first-person view with its boxes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from aod_lerobot.avdb.scene import Scene
from aod_lerobot.errors import UnknownNameError


def _layout_of(scene: Scene) -> dict | None:
    from aod_lerobot.avdb.synth.generate import LAYOUT_FILE

    path = scene.root / LAYOUT_FILE
    return json.loads(path.read_text())["layout"] if path.is_file() else None


def draw_map(scene: Scene, out: str | Path, *, path: list[str] | None = None, title: str | None = None) -> Path:
    """Positions, headings, walls and furniture (when the scan says where they are) and object locations."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 7))
    plot_map(scene, ax)
    if path:
        p = np.array([scene.poses[scene.index[n], :2] for n in path])
        ax.plot(p[:, 0], p[:, 1], "-o", color="tab:red", ms=3, lw=1.5, label="path", zorder=4)
    ax.set_title(title or f"{scene.name}: {len(scene)} images, {scene.n_positions} positions, {scene.n_rotations} headings")
    ax.legend(loc="upper right", fontsize=7)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return out


def plot_map(scene: Scene, ax: object) -> None:
    """The top-down map on a matplotlib axis (what `draw_map` and the episode viewer draw over)."""
    import matplotlib.patches as mpatches

    layout = _layout_of(scene)
    id_to_name = scene.id_to_name
    if layout is not None:
        for b in layout["blocks"]:
            (x0, y0, _), (x1, y1, _) = b["lo"], b["hi"]
            if b["kind"] == "wall":
                ax.add_patch(mpatches.Rectangle((x0, y0), x1 - x0, y1 - y0, color="0.2" if b["lo"][2] == 0 else "0.75"))
            elif b["kind"] == "object":
                ax.plot((x0 + x1) / 2, (y0 + y1) / 2, marker="*", ms=11, color=b["colour"], mec="k", mew=0.6)
                ax.annotate(
                    id_to_name.get(b["instance_id"], str(b["instance_id"]))[:18],
                    ((x0 + x1) / 2, (y0 + y1) / 2),
                    fontsize=6,
                    xytext=(3, 3),
                    textcoords="offset points",
                )
            else:
                ax.add_patch(mpatches.Rectangle((x0, y0), x1 - x0, y1 - y0, fc=b["colour"], ec="k", lw=0.5, alpha=0.6))
    else:
        # Without a layout, estimate object locations from where each instance is seen largest.
        for iid in sorted({b.instance_id for bs in scene.boxes for b in bs}):
            best = max(((b.width * b.height, i) for i, bs in enumerate(scene.boxes) for b in bs if b.instance_id == iid), default=None)
            if best:
                x, y, _ = scene.poses[best[1]]
                ax.plot(x, y, marker="*", ms=9, color="tab:red")
                ax.annotate(id_to_name.get(iid, str(iid))[:18], (x, y), fontsize=6)
    xy = scene.poses[:, :2]
    ax.scatter(xy[:, 0], xy[:, 1], s=6, c="tab:blue", zorder=3, label="images (positions)")
    L = 0.35 * scene.translation_step
    ax.quiver(
        xy[:, 0],
        xy[:, 1],
        np.cos(scene.poses[:, 2]) * L,
        np.sin(scene.poses[:, 2]) * L,
        angles="xy",
        scale_units="xy",
        scale=1,
        width=0.0015,
        color="tab:blue",
        alpha=0.35,
    )
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def draw_view(scene: Scene, image: str, out: str | Path) -> Path:
    """The RGB image with its boxes and instance names."""
    import cv2

    rgb = annotated_view(scene, image)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), rgb[:, :, ::-1])
    return out


def annotated_view(scene: Scene, image: str, instance_id: int | None = None) -> np.ndarray:
    """The RGB image (scaled up to about 640 px wide) with its boxes — only `instance_id`'s when given."""
    import cv2

    if image not in scene.index:
        raise UnknownNameError(f"{scene.name} has no image {image!r}")
    rgb = scene.rgb(image).copy()
    scale = max(1, int(round(640 / rgb.shape[1])))
    if scale > 1:
        rgb = cv2.resize(rgb, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    for b in scene.boxes[scene.index[image]]:
        if instance_id is not None and b.instance_id != instance_id:
            continue
        p1, p2 = (int(b.x1 * scale), int(b.y1 * scale)), (int(b.x2 * scale) - 1, int(b.y2 * scale) - 1)
        cv2.rectangle(rgb, p1, p2, (255, 40, 40), 2)
        label = f"{scene.id_to_name.get(b.instance_id, b.instance_id)} (d{b.difficulty})"
        cv2.putText(rgb, label, (p1[0], max(12, p1[1] - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 0), 1, cv2.LINE_AA)
    return rgb
