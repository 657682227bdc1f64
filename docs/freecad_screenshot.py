"""Make docs/freecad.png: a converted part's model.FCStd open in FreeCAD's GUI, its sketch in edit mode.

    apt-get install -y freecad xvfb
    .venv/bin/python docs/freecad_screenshot.py [PROGRAM.json] [-o docs/freecad.png]

Writes the program's model.FCStd (secad.cad.freecad.write_freecad) into a temporary folder, opens it
in the `freecad` GUI under Xvfb, renders the model (isometric) and Sketch0 in edit mode (the camera on
its plane) with FreeCAD's own offscreen renderer, grabs the sketcher's task panel (solver messages
with the degrees of freedom, the named dimensions) from the window, and puts the three side by side.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import tempfile
from pathlib import Path

from PIL import Image, ImageChops

from secad.cad.freecad import write_freecad
from secad.cad.program import load_program

ROOT = Path(__file__).resolve().parent.parent

# Run by the GUI: timers let the window and the sketcher's task panel come up between the steps.
GUI_MACRO = r"""
import os
import FreeCAD as App, FreeCADGui as Gui
from PySide2 import QtCore, QtWidgets

doc = App.openDocument(os.path.join(FOLDER, "model.FCStd"))
window = Gui.getMainWindow()
window.resize(1280, 800)
sketch = doc.getObject("Sketch0")


def model_view():
    Gui.activateWorkbench("PartDesignWorkbench")
    view = Gui.getDocument(doc.Name).activeView()
    view.viewIsometric()
    view.fitAll()
    Gui.updateGui()
    view.saveImage(os.path.join(FOLDER, "model.png"), 640, 560, "White")
    Gui.getDocument(doc.Name).setEdit(sketch)
    QtCore.QTimer.singleShot(2500, sketch_view)


def sketch_view():
    box, rotation = sketch.Shape.BoundBox, sketch.Placement.Rotation
    normal, axis = rotation.multVec(App.Vector(0, 0, 1)), rotation.Axis
    eye = box.Center + normal * 2 * box.DiagonalLength
    Gui.getDocument(doc.Name).activeView().setCamera(
        f"OrthographicCamera {{ viewportMapping ADJUST_CAMERA position {eye.x} {eye.y} {eye.z} "
        f"orientation {axis.x} {axis.y} {axis.z} {rotation.Angle} nearDistance 0.001 "
        f"farDistance {5 * box.DiagonalLength} focalDistance {2 * box.DiagonalLength} "
        f"height {1.5 * max(box.XLength, box.YLength, box.ZLength)} }}"
    )
    for combo in window.findChildren(QtWidgets.QComboBox):  # list the named dimensions
        items = [combo.itemText(i) for i in range(combo.count())]
        if "Named" in items:
            combo.setCurrentIndex(items.index("Named"))
    for dock in window.findChildren(QtWidgets.QDockWidget):
        if "Combo" in dock.windowTitle():
            window.resizeDocks([dock], [380], QtCore.Qt.Horizontal)
    Gui.updateGui()
    QtCore.QTimer.singleShot(1000, shoot)


def shoot():
    Gui.getDocument(doc.Name).activeView().saveImage(os.path.join(FOLDER, "sketch.png"), 640, 560, "Current")
    window.grab().save(os.path.join(FOLDER, "window.png"))
    os._exit(0)


QtCore.QTimer.singleShot(3000, model_view)
"""


def compose(folder: Path, target: Path, width: int = 1200) -> None:
    panel = Image.open(folder / "window.png").convert("RGB").crop((0, 140, 396, 745))
    sketch = Image.open(folder / "sketch.png").convert("RGB")
    model = Image.open(folder / "model.png").convert("RGB")
    left, top, right, bottom = ImageChops.difference(model, Image.new("RGB", model.size, "white")).getbbox()
    pad = 30  # white around the part, which the renderer leaves much more of
    box = (max(left - pad, 0), max(top - pad, 0), min(right + pad, model.width), min(bottom + pad, model.height))
    model = model.crop(box)
    height = panel.height
    sketch, model = (image.resize((round(image.width * height / image.height), height)) for image in (sketch, model))
    sheet = Image.new("RGB", (panel.width + sketch.width + model.width, height), "white")
    sheet.paste(panel, (0, 0))
    sheet.paste(sketch, (panel.width, 0))
    sheet.paste(model, (panel.width + sketch.width, 0))
    sheet = sheet.resize((width, round(height * width / sheet.width)), Image.LANCZOS)
    sheet.quantize(colors=128).save(target, optimize=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "program", nargs="?", type=Path, default=ROOT / "tests/data/programs/converted_118269_fa4b08d7_0000.json"
    )
    parser.add_argument("-o", "--output", type=Path, default=ROOT / "docs" / "freecad.png")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as work:
        folder = Path(work)
        write_freecad(load_program(args.program), folder)
        (folder / "shot.py").write_text(f"FOLDER = {str(folder)!r}\n" + GUI_MACRO)
        # FreeCAD's start page is a Qt WebEngine view, which refuses to run as root in its sandbox
        environment = {**os.environ, "QTWEBENGINE_DISABLE_SANDBOX": "1"}
        subprocess.run(
            ["xvfb-run", "-a", "-s", "-screen 0 1280x900x24 +extension GLX", "freecad", str(folder / "shot.py")],
            check=True, capture_output=True, timeout=300, env=environment,
        )  # fmt: skip
        compose(folder, args.output)
    print(f"wrote {args.output} ({args.output.stat().st_size // 1024} KB)")


if __name__ == "__main__":
    main()
