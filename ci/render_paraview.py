# Renders an exported pile with ParaView itself (the README's screenshot):
#   bash ci/render_paraview.sh runs/quick/jobs/<id>/vtk [pre] [out.png]
# (which runs `xvfb-run -a pvbatch ci/render_paraview.py …`; Debian's `pvbatch` needs the
# `python3-paraview` package and an X display).
# Particles coloured by pressure p = -(sxx + syy)/2 (N/m, positive in compression); force
# chains as lines from centre to centre: contacts carrying more than the mean normal force in
# black and thick, the other loaded contacts thin and grey.
import sys

from paraview import servermanager
from vtk.util.numpy_support import vtk_to_numpy

from paraview.simple import (
    ColorBy,
    GetActiveViewOrCreate,
    GetColorTransferFunction,
    GetScalarBar,
    OpenDataFile,
    Render,
    ResetCamera,
    SaveScreenshot,
    Show,
    Threshold,
)

vtk_dir = sys.argv[1]
state = sys.argv[2] if len(sys.argv) > 2 else "pre"
out = sys.argv[3] if len(sys.argv) > 3 else "pile.png"

view = GetActiveViewOrCreate("RenderView")
WIDTH, HEIGHT = 1400, 400
view.ViewSize = [WIDTH, HEIGHT]
view.Background = [1.0, 1.0, 1.0]
try:
    view.UseColorPaletteForBackground = 0
except AttributeError:
    pass
view.OrientationAxesVisibility = 0

particles = OpenDataFile(f"{vtk_dir}/{state}/particles.vtp")
shown = Show(particles, view)
ColorBy(shown, ("CELLS", "pressure"))
lut = GetColorTransferFunction("pressure")
lut.ApplyPreset("Viridis (matplotlib)", True)
shown.RescaleTransferFunctionToDataRange(False, True)
shown.SetScalarBarVisibility(view, True)
bar = GetScalarBar(lut, view)
bar.Title = "pressure p = -(sxx+syy)/2  [N/m]"
bar.ComponentTitle = ""
bar.TitleColor = [0, 0, 0]
bar.Orientation = "Horizontal"
bar.WindowLocation = "Any Location"
bar.Position = [0.03, 0.78]
bar.ScalarBarLength = 0.3
bar.LabelColor = [0, 0, 0]

contacts = OpenDataFile(f"{vtk_dir}/{state}/contacts.vtp")
fn = vtk_to_numpy(servermanager.Fetch(contacts).GetCellData().GetArray("fn"))
mean_fn = float(fn[fn > 0].mean()) if (fn > 0).any() else 0.0


def chains(lower, upper, colour, width):
    band = Threshold(Input=contacts)
    band.Scalars = ["CELLS", "fn"]
    try:
        band.LowerThreshold = lower
        band.UpperThreshold = upper
    except AttributeError:  # ParaView < 5.10
        band.ThresholdRange = [lower, upper]
    shown = Show(band, view)
    ColorBy(shown, None)
    shown.AmbientColor = colour
    shown.DiffuseColor = colour
    shown.LineWidth = width
    return shown


chains(1e-12, mean_fn, [0.55, 0.55, 0.55], 1.0)
chains(mean_fn, 1e300, [0.0, 0.0, 0.0], 3.0)
print(f"{fn.size} contacts, mean normal force {mean_fn:.4g} N, strong ones drawn thick")

# Frame the pile: parallel projection, the particles' bounding box filling the width.
x0, x1, y0, y1, _, _ = servermanager.Fetch(particles).GetBounds()
cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
ResetCamera(view)
view.CameraParallelProjection = 1
view.CameraViewUp = [0.0, 1.0, 0.0]
scale = 1.03 * max((y1 - y0) / 2, (x1 - x0) / 2 * HEIGHT / WIDTH)
cy = y0 + 0.93 * scale  # the floor near the bottom edge, room for the colour bar above
view.CameraFocalPoint = [cx, cy, 0.0]
view.CameraPosition = [cx, cy, 1.0]
view.CameraParallelScale = scale
Render(view)
SaveScreenshot(out, view, ImageResolution=[WIDTH, HEIGHT])
print(f"wrote {out}")
