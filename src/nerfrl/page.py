"""One HTML page per experiment: what its plan built and what the artifacts show, in a folder
that opens anywhere (index.html and copies of its images under assets/, relative links only, no
network), so a study can be read, mailed or published without the store.

The page holds the plan (each node's stage, id, label, status and inputs: the lineage every
manifest records), the compare nodes' learning curves and IQM tables, each encoder's
representation report beside its untrained self (the epoch-0 report of the same artifact) and its
reconstruction grids, a rollout GIF per method from its best checkpoint where an eval artifact
recorded one, and the geometry of the rendered surfaces. `write_page` reads only the store.
"""

from __future__ import annotations

import html
import math
import re
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from nerfrl.store import Artifact, Store

if TYPE_CHECKING:
    from nerfrl.experiment import Node, Plan

PAGE = "index.html"
ASSETS = "assets"
PAGES = "pages"
"""The folder under the store root that holds each experiment's page by default."""
REPORT = (
    ("psnr_region", "PSNR in the objects' region (dB)"),
    ("psnr_full", "PSNR of the full image (dB)"),
    ("psnr_region_gain", "region PSNR over the mean image (dB)"),
    ("val_accuracy", "contrastive top-1 accuracy"),
    ("linear_r2_mean", "linear probe R²"),
    ("knn_r2_mean", "kNN probe R²"),
    ("mlp_r2_mean", "MLP probe R²"),
    ("iou_mean", "surface IoU"),
)
"""The representation report's headline (nerfrl.models.train.HEADLINE, which the pretrain
manifest's metrics hold, each also as untrained_<key>) with what each measures."""
STYLE = """
body { font: 15px/1.45 system-ui, sans-serif; margin: 2em auto; max-width: 1150px; color: #222; }
h1, h2, h3 { font-weight: 600; } h2 { border-bottom: 1px solid #ccc; margin-top: 2em; }
table { border-collapse: collapse; margin: 0.8em 0; font-size: 13px; }
th, td { border: 1px solid #ddd; padding: 3px 8px; text-align: left; vertical-align: top; }
th { background: #f4f4f4; } td { font-variant-numeric: tabular-nums; }
code { font-size: 12px; } figure { display: inline-block; margin: 0.5em 1em 0.5em 0; }
img { max-width: 100%; border: 1px solid #eee; } figcaption { font-size: 13px; color: #555; }
.missing { color: #a60; } .reused { color: #080; } .note { white-space: pre-line; color: #444; }
"""
LOADED = """
window.addEventListener("load", () => {
  const images = Array.from(document.images);
  const ok = images.filter((i) => i.complete && i.naturalWidth > 0).length;
  document.body.setAttribute("data-images-loaded", ok + "/" + images.length);
});
"""
"""Marks <body> with how many of the page's images loaded (the browser test reads it)."""


def default_dir(plan: Plan, store: Store) -> Path:
    """`<store>/pages/<experiment name>/`: beside the artifacts it shows."""
    return store.root / PAGES / re.sub(r"[^A-Za-z0-9._-]+", "-", plan.experiment.name)


def write_page(
    plan: Plan, store: Store, out: Path, reused: Mapping[str, bool] | None = None
) -> Path:
    """Write `out`/index.html and the images it shows into `out`/assets/; return the page.

    reused: node id -> whether the store held it before this run (`plan.status(store)` taken
    before running), so the plan says reused or ran; without it, built or not built.
    """
    out = Path(out)
    (out / ASSETS).mkdir(parents=True, exist_ok=True)
    page = _Page(plan, store, out, reused)
    body = "".join(
        (
            page.plan_section(),
            page.curves_section(),
            page.encoders_section(),
            page.rollouts_section(),
            page.geometry_section(),
        )
    )
    name = html.escape(plan.experiment.name)
    note = plan.experiment.note
    text = (
        f'<!doctype html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>{name}</title><style>{STYLE}</style></head>\n<body>"
        f"<h1>Experiment {name}</h1>"
        + (f'<p class="note">{html.escape(note)}</p>' if note else "")
        + f"{body}<script>{LOADED}</script></body></html>\n"
    )
    (out / PAGE).write_text(text)
    return out / PAGE


class _Page:
    """The sections of one page; `image` copies what a section shows into assets/."""

    def __init__(
        self, plan: Plan, store: Store, out: Path, reused: Mapping[str, bool] | None
    ) -> None:
        self.plan, self.out, self.reused = plan, out, reused
        self.by_id = {n.id: n for n in plan.nodes}
        self.built = {n.id: a for n in plan.nodes if (a := store.find(n.stage, n.id))}

    def built_nodes(self, stage: str) -> list[tuple[Node, Artifact]]:
        return [
            (n, self.built[n.id])
            for n in self.plan.nodes
            if n.stage == stage and n.id in self.built
        ]

    def asset(self, a: Artifact, file: Path) -> str:
        """Copy one file of an artifact into assets/; its relative link."""
        rel = file.relative_to(a.path).as_posix()
        name = f"{a.stage}-{a.id[:12]}-{rel.replace('/', '-')}"
        shutil.copyfile(file, self.out / ASSETS / name)
        return f"{ASSETS}/{name}"

    def image(self, a: Artifact, file: Path, caption: str) -> str:
        src = self.asset(a, file)
        return (
            f'<figure><img src="{src}" alt="{html.escape(caption)}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>"
        )

    # ---- sections -------------------------------------------------------------------------------
    def plan_section(self) -> str:
        rows = []
        for n in self.plan.nodes:
            a = self.built.get(n.id)
            inputs = a.manifest.get("inputs", {}) if a else {s: m.id for s, m in n.inputs.items()}
            links = "<br>".join(self.input_link(slot, id) for slot, id in sorted(inputs.items()))
            rows.append(
                [
                    html.escape(n.stage),
                    f'<code id="n-{n.id[:12]}">{n.id[:12]}</code>',
                    html.escape(n.label),
                    self.status(n, a),
                    links or "–",
                ]
            )
        done = len(self.built)
        return (
            f"<h2>Plan</h2><p>{len(self.plan.nodes)} artifacts, {done} built. Inputs are each "
            "artifact's lineage as its manifest records it (ids; a link goes to the input).</p>"
            + _table(["stage", "id", "what", "status", "inputs"], rows)
        )

    def status(self, n: Node, a: Artifact | None) -> str:
        if a is None:
            return '<span class="missing">not built</span>'
        if self.reused is None:
            return "built"
        return '<span class="reused">reused</span>' if self.reused.get(n.id) else "ran"

    def input_link(self, slot: str, id: str) -> str:
        up = self.by_id.get(id)
        what = f"{up.stage} " if up else ""
        return f'{html.escape(slot)}: <a href="#n-{id[:12]}">{what}<code>{id[:12]}</code></a>'

    def curves_section(self) -> str:
        parts = []
        for env, node in self.plan.compares.items():
            a = self.built.get(node.id)
            parts.append(f"<h3>{html.escape(env)} <code>{node.id[:12]}</code></h3>")
            if a is None:
                parts.append('<p class="missing">compare not built</p>')
                continue
            figures = sorted(a.path.glob("curves_*.png"))
            parts += [self.image(a, f, f"learning curves: {f.stem[7:]}") for f in figures]
            summary = a.path / "summary.md"
            if summary.is_file() and (table := _markdown_table(summary.read_text())):
                parts.append(_table(table[0], table[1:], escape=True))
            if (a.path / "summary.csv").is_file():
                link = self.asset(a, a.path / "summary.csv")
                parts.append(f'<p><a href="{link}">summary.csv</a></p>')
        return "<h2>Learning curves</h2>" + "".join(parts) if parts else ""

    def encoders_section(self) -> str:
        parts = []
        for n, a in self.built_nodes("pretrain"):
            m = a.manifest.get("metrics", {})
            rows = [
                [html.escape(what), _num(m.get(key)), _num(m.get(f"untrained_{key}"))]
                for key, what in REPORT
                if key in m or f"untrained_{key}" in m
            ]
            parts.append(
                f"<h3>{html.escape(n.label)} <code>{a.id[:12]}</code></h3>"
                f"<p>{m.get('steps', '?')} steps, best epoch {m.get('best_epoch', '?')}; "
                "held-out episodes.</p>" + _table(["report", "trained", "untrained"], rows)
            )
            if (a.path / "quality.png").is_file():
                parts.append(self.image(a, a.path / "quality.png", "report against steps"))
            for grid in sorted((a.path / "grids").glob("*.png")):
                parts.append(self.image(a, grid, f"reconstructions, {grid.stem.replace('_', ' ')}"))
        if not parts:
            return ""
        return (
            "<h2>What the encoders learned</h2><p>Each encoder's representation report beside "
            "the same encoder before its first step.</p>" + "".join(parts)
        )

    def rollouts_section(self) -> str:
        shown: dict[tuple[str, str], str] = {}
        evals = sorted(self.built_nodes("eval"), key=lambda na: na[0].cfg.mask_perturb != "none")
        for n, a in evals:
            m = a.manifest.get("metrics", {})
            gifs = sorted((a.path / "videos").glob("*.gif"))
            key = (str(m.get("env", "")), str(m.get("method", n.label)))
            if n.cfg.checkpoint != "best" or not gifs or key in shown:
                continue
            perturb = "" if n.cfg.mask_perturb == "none" else f", masks {n.cfg.mask_perturb}"
            caption = (
                f"{key[1]} on {key[0]}, best checkpoint (step {m.get('checkpoint_step', '?')})"
                f"{perturb}: success {_num(m.get('success_rate'))} [{_num(m.get('ci_low'))}, "
                f"{_num(m.get('ci_high'))}] over {m.get('episodes', '?')} test episodes"
            )
            shown[key] = self.image(a, gifs[0], caption)
        if not shown:
            return ""
        return "<h2>Rollouts</h2>" + "".join(shown.values())

    def geometry_section(self) -> str:
        rendered = [(n, a) for n, a in self.built_nodes("render") if "iou_mean" in _metrics(a)]
        if not rendered:
            return ""
        objects = sorted(
            {k[4:] for _, a in rendered for k in _metrics(a) if k.startswith("iou_")} - {"mean"}
        )
        rows, figures = [], []
        for n, a in rendered:
            m = _metrics(a)
            rows.append(
                [
                    html.escape(n.label.removesuffix(" render")),
                    str(m.get("epoch", "?")),
                    *(_num(m.get(f"iou_{o}")) for o in objects),
                    _num(m.get("chamfer_mm_mean")),
                ]
            )
            if (a.path / "mesh.png").is_file():
                figures.append(self.image(a, a.path / "mesh.png", f"{n.label}: surfaces"))
        head = ["encoder", "epoch", *(f"IoU {o}" for o in objects), "Chamfer mean (mm)"]
        return (
            "<h2>Geometry of the extracted surfaces</h2><p>Held-out samples.</p>"
            + _table([html.escape(h) for h in head], rows)
            + "".join(figures)
        )


def _metrics(a: Artifact) -> dict[str, Any]:
    return a.manifest.get("metrics", {})


def _num(v: Any) -> str:
    if isinstance(v, bool) or not isinstance(v, int | float):
        return "–" if v is None else html.escape(str(v))
    if isinstance(v, float) and math.isnan(v):
        return "–"
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def _table(head: list[str], rows: list[list[str]], escape: bool = False) -> str:
    """An HTML table of cells that are HTML already (or text, with `escape`)."""

    def row(tag: str, cells: list[str]) -> str:
        inner = "".join(f"<{tag}>{html.escape(c) if escape else c}</{tag}>" for c in cells)
        return f"<tr>{inner}</tr>"

    return "<table>" + row("th", head) + "".join(row("td", r) for r in rows) + "</table>"


def _markdown_table(text: str) -> list[list[str]]:
    """The rows of a pipe table (compare's summary.md), header first, without the rule."""
    rows = []
    for line in text.splitlines():
        if line.startswith("|") and not re.fullmatch(r"[|\-: ]+", line):
            rows.append([c.strip() for c in line.strip().strip("|").split("|")])
    return rows
