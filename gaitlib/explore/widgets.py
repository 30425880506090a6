"""The explorer's controls (ipywidgets): run, seed, speed and incline, personalization and export, wired to an
``Explorer``; every change redraws the view. The walk, and its online estimate, is drawn when its tab is shown (the
first view needs only the live one; the data file's walks are listed then), and nothing is written before a person
presses Export."""

from __future__ import annotations

import html

import ipywidgets as w

from gaitlib.common.validation import ParamsError
from gaitlib.deploy.personal import CHOICES

from .app import PERSONAL_SOURCES, SYNTHETIC_WALK, Explorer, download_link
from .sources import SEED_MEAN, STRIDES_COLUMNS

LAYOUT = w.Layout(width="420px")
WALK_TAB = 1
MEASUREMENT_LABELS = {"hip": "hip only", "all": "all joints"}  # params/estimation.yaml measurement_sets, named


class ExplorerWidgets:
    """The widgets of one explorer; ``box`` is what a notebook displays."""

    def __init__(self, explorer: Explorer):
        self.explorer = e = explorer
        cases = sorted({r.case for r in e.runs})
        encodings = sorted({r.encoding for r in e.runs})
        style = {"description_width": "110px"}
        self.case = w.Dropdown(options=[(f"case {c}", c) for c in cases], value=e.run.case, description="case",
                               style=style)
        self.encoding = w.Dropdown(options=encodings, value=e.run.encoding, description="phase input", style=style)
        self.model = w.Dropdown(description="model", style=style, layout=LAYOUT)
        self.seed = w.Dropdown(description="seed", style=style)
        speeds, inclines = e.data.speeds_mps, e.data.inclines_deg
        self.speed = w.FloatSlider(description="speed (m/s)", step=0.01, readout_format=".2f", style=style,
                                   layout=LAYOUT, continuous_update=True)
        self.incline = w.FloatSlider(description="incline (deg)", step=0.1, readout_format="+.1f", style=style,
                                     layout=LAYOUT, continuous_update=True)
        self.grid_note = w.HTML(f"data grid: speeds {', '.join(f'{s:g}' for s in speeds)} m/s; inclines "
                                f"{', '.join(f'{i:+g}' for i in inclines)} deg (dots in the task plane)")
        self.query = w.Text(description="query by hand", placeholder="speed m/s, incline deg (e.g. 1.3, 4)",
                            style=style, layout=LAYOUT, continuous_update=False)
        self.title = w.HTML()
        self.image = w.Image(format="png")
        self.status = w.HTML()
        self.walk_image = w.Image(format="png")
        self.walk_source = w.Dropdown(options=[("synthetic ramp walk", SYNTHETIC_WALK)], value=SYNTHETIC_WALK,
                                      description="walk", style=style, layout=w.Layout(width="560px",
                                                                                       display="none"))
        self.measurement = w.ToggleButtons(description="measuring", style=style)
        self.walk_status = w.HTML()
        self._build_personal(style)
        self.export_curve = w.Button(description="Export curve (CSV)", layout=w.Layout(width="200px"))
        self.export_npz = w.Button(description="Export personalized controller.npz",
                                   layout=w.Layout(width="300px"))
        self.exported = w.HTML()
        for control, name in ((self.model, "model"), (self.seed, "seed"), (self.speed, "speed"),
                              (self.incline, "incline"), (self.image, "image"), (self.walk_image, "walk"),
                              (self.walk_source, "walk-source"), (self.measurement, "measurement"),
                              (self.walk_status, "walk-status")):
            control.add_class(f"explore-{name}")  # stable handles for a browser test
        self._quiet = False  # True while the widgets are set from the explorer, not by a person
        self._refresh_models()
        self._sync_sliders()
        for control in (self.case, self.encoding):
            control.observe(lambda _: self._on_run_filter(), "value")
        self.model.observe(lambda _: self._on_run(), "value")
        self.seed.observe(lambda _: self._on_run(), "value")
        self.speed.observe(lambda _: self._on_slider(), "value")
        self.incline.observe(lambda _: self._on_slider(), "value")
        self.query.observe(lambda _: self._on_query(), "value")
        self.apply.on_click(lambda _: self._on_personalize())
        self.export_curve.on_click(lambda _: self._on_export(e.export_csv, "the curve as CSV"))
        self.export_npz.on_click(lambda _: self._on_export(e.export_controller, "the personalized controller"))
        live = w.VBox([w.HBox([w.VBox([self.case, self.encoding, self.model, self.seed]),
                               w.VBox([self.speed, self.incline, self.grid_note, self.query])]),
                       self.title, self.image, self.status,
                       w.HBox([self.export_curve, self.export_npz]), self.exported])
        self.walk_source.observe(lambda _: self._on_walk_choice(), "value")
        self.measurement.observe(lambda _: self._on_walk_choice(), "value")
        walk_box = w.VBox([w.HBox([self.walk_source, self.measurement]), self.walk_status, self.walk_image])
        self.tabs = tabs = w.Tab([live, walk_box, self.personal_box])
        for k, name in enumerate(("live view", "walk", "personalize")):
            tabs.set_title(k, name)
        self._walk_drawn = False  # for the chosen run, personalization, walk and measurement set
        self._walks_listed = False  # the walk choices are read when the walk tab is first shown
        tabs.observe(lambda _: self._walk_if_shown(), "selected_index")
        self.box = w.VBox([tabs])
        self.redraw()

    def _build_personal(self, style: dict) -> None:
        e = self.explorer
        speed, incline = e.data.calibration_task()
        self.personal_source = w.Dropdown(options=PERSONAL_SOURCES, value="none", description="strides from",
                                          style=style)
        try:
            subjects = e.data.subjects()
        except (OSError, ValueError, KeyError) as err:  # the data file moved: CSV strides still work
            subjects, self._subjects_error = [], str(err)
        self.subject = w.Dropdown(options=subjects, description="subject", style=style)
        self.n_strides = w.IntSlider(value=5, min=1, max=20, description="strides (k)", style=style)
        self.csv_path = w.Text(description="strides CSV", placeholder="path/to/strides.csv", style=style,
                               layout=LAYOUT)
        self.calibration_speed = w.FloatText(value=speed, description="recorded at m/s", style=style)
        self.calibration_incline = w.FloatText(value=incline, description="and deg", style=style)
        self.method = w.Dropdown(options=CHOICES, value="recommended", description="method", style=style)
        self.apply = w.Button(description="Personalize", button_style="primary")
        self.personal_status = w.HTML()
        layout = (f"A CSV holds one row per stride and phase sample: columns <code>{', '.join(STRIDES_COLUMNS)}, "
                  f"{', '.join(e.data.joints)}</code>; <code>sample</code> 0-149 is phase sample/149; angles in "
                  "degrees (k strides x 150 samples x 3 joints, as <code>Controller.personalized</code> takes).")
        caveat = ("The population models here trained on every subject, this one included; the study's held-out "
                  "numbers (table T10) come from the leave-one-subject-out folds.")
        self.personal_box = w.VBox([self.personal_source, self.subject, self.n_strides, self.csv_path,
                                    w.HBox([self.calibration_speed, self.calibration_incline]), self.method,
                                    self.apply, self.personal_status, w.HTML(f"<small>{layout}<br>{caveat}</small>")])

    # ---- handlers -------------------------------------------------------------------------------------------
    def _matching_runs(self) -> list[int]:
        return [k for k, r in enumerate(self.explorer.runs)
                if r.case == self.case.value and r.encoding == self.encoding.value]

    def _refresh_models(self) -> None:
        """The model list for the chosen case and phase input, keeping the current run when it is there."""
        runs = self.explorer.runs
        matching = self._matching_runs()
        current = runs.index(self.explorer.run)
        self._quiet = True
        self.model.options = [(runs[k].label, k) for k in matching]
        self.model.value = current if current in matching else (matching[0] if matching else None)
        self._quiet = False
        self._refresh_seeds()

    def _refresh_seeds(self) -> None:
        run = None if self.model.value is None else self.explorer.runs[self.model.value]
        if run is not None and run.kind == "baseline":  # its one fit (a Dropdown cannot show the value None)
            options = [("one fit", SEED_MEAN)]
        elif run is not None and len(run.seeds) == 1:
            options = [(f"seed {run.seeds[0]}", run.seeds[0])]
        else:
            options = [("mean of seeds", SEED_MEAN)] + [(f"seed {s}", s) for s in (run.seeds if run else ())]
        self._quiet = True
        self.seed.options = options
        self.seed.value = (self.explorer.seed if any(v == self.explorer.seed for _, v in options)
                           else options[0][1])
        self._quiet = False

    def _sync_sliders(self) -> None:
        """Slider limits at the chosen run's trained range (a slider stops there), the query kept inside it."""
        ranges = self.explorer.controller.trained_ranges
        self._quiet = True
        for slider, name, value in ((self.speed, "speed_mps", self.explorer.speed_mps),
                                    (self.incline, "incline_deg", self.explorer.incline_deg)):
            low, high = ranges[name]
            slider.max = max(high, slider.min)
            slider.min, slider.max = low, high
            slider.value = min(max(value, low), high)
        self._quiet = False
        self.explorer.speed_mps, self.explorer.incline_deg = self.speed.value, self.incline.value

    def _on_run_filter(self) -> None:
        if not self._quiet:
            self._refresh_models()
            self._on_run()

    def _on_run(self) -> None:
        if self._quiet:
            return
        if self.model.value is None:
            self.status.value = "<b>no trained run for this case and phase input</b>"
            return
        run = self.explorer.runs[self.model.value]
        seed = self.seed.value if self.seed.value in (*run.seeds, SEED_MEAN) else SEED_MEAN  # another run's seed
        self.explorer.choose(run, seed)
        self._refresh_seeds()
        self._sync_sliders()
        self.personal_status.value = ""
        self.redraw()
        self._walk_stale()

    def _on_slider(self) -> None:
        if self._quiet:
            return
        self.explorer.speed_mps, self.explorer.incline_deg = self.speed.value, self.incline.value
        self.redraw()

    def _on_query(self) -> None:
        try:
            speed, incline = (float(part) for part in self.query.value.split(","))
            self.explorer.set_query(speed, incline)
        except ValueError as err:
            self.status.value = f"<span style='color:#b00'>query {html.escape(self.query.value)!s}: " \
                                f"{html.escape(str(err))}</span>"
            return
        self.speed.value, self.incline.value = speed, incline

    def _on_personalize(self) -> None:
        e = self.explorer
        try:
            e.personalize(self.personal_source.value, self.subject.value or "", self.n_strides.value,
                          self.csv_path.value, self.method.value,
                          (self.calibration_speed.value, self.calibration_incline.value))
        except (OSError, ValueError, KeyError) as err:  # KeyError: a data file moved since the study (its strides)
            self.personal_status.value = f"<span style='color:#b00'>{html.escape(str(err))}</span>"
            return
        self.personal_status.value = html.escape(e.personal_note or "population controller")
        self.redraw()
        self._walk_stale()

    def _on_export(self, export, what: str) -> None:
        try:
            path = export()
        except (OSError, ValueError) as err:
            self.exported.value = f"<span style='color:#b00'>{html.escape(str(err))}</span>"
            return
        self.exported.value = download_link(path, f"download {what}")

    def close(self) -> None:
        """Close every widget of this explorer (a page that asked for another view replaces it)."""
        def close_all(widget) -> None:
            for child in getattr(widget, "children", ()):
                close_all(child)
            widget.close()

        close_all(self.box)

    def redraw(self) -> None:
        image, title = self.explorer.draw(titled=False)  # the title is the HTML line above the image
        self.image.value = image
        self.title.value = f"<b class='explore-title'>{html.escape(title)}</b>"
        note = self.explorer.personal_note
        self.status.value = html.escape(note) if note else ""

    def _list_walks(self) -> None:
        """The walk tab's choices, the first time it is shown: the recorded walks (offered only when the data file
        has them) and params/estimation.yaml's measurement sets."""
        self._walks_listed = True
        e = self.explorer
        try:
            sets = e.measurement_sets()
        except ParamsError as err:
            self.walk_status.value = f"<span style='color:#b00'>{html.escape(str(err))}</span>"
            return
        choices = e.walk_choices()
        self._quiet = True
        self.measurement.options = [(MEASUREMENT_LABELS.get(name, name), name) for name in sets]
        self.measurement.value = e.measurement_set or sets[0]
        self.walk_source.options = choices
        self.walk_source.value = e.walk_choice
        self.walk_source.layout.display = None if len(choices) > 1 else "none"
        self._quiet = False

    def _on_walk_choice(self) -> None:
        if self._quiet:
            return
        self.explorer.choose_walk(self.walk_source.value, self.measurement.value)
        self._walk_stale()

    def redraw_walk(self) -> None:
        if not self._walks_listed:
            self._list_walks()
        e = self.explorer
        self.walk_status.value = "<small>estimating along the walk ...</small>"  # sent before the filter runs
        try:
            self.walk_image.value = e.walk_png()
        except (OSError, ValueError) as err:  # ParamsError is a ValueError: the walk tab's params, named
            self.walk_status.value = f"<span style='color:#b00'>{html.escape(str(err))}</span>"
            return
        finally:
            self._walk_drawn = True
        note = "" if len(self.walk_source.options) > 1 else e.data.walks_note
        self.walk_status.value = (f"<small>drawn in {e.walk_seconds[-1]:.2f} s"
                                  f"{'; ' + html.escape(note) if note else ''}</small>")

    def _walk_stale(self) -> None:
        """The run or personalization changed: redraw the walk now if it is on screen, else when it is shown."""
        self._walk_drawn = False
        self._walk_if_shown()

    def _walk_if_shown(self) -> None:
        if self.tabs.selected_index == WALK_TAB and not self._walk_drawn:
            self.redraw_walk()
