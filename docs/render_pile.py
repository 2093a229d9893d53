# Renders an exported pile with ParaView itself (the README's screenshot):
#   xvfb-run -a pvbatch docs/render_pile.py runs/quick/jobs/<id>/vtk [pre] [out.png]
# Particles coloured by pressure p = -(sxx + syy)/2 (N/m, positive in compression), force
# chains as black lines from centre to centre, their width growing with the normal force.
import sys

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
    Tube,
)

vtk_dir = sys.argv[1]
state = sys.argv[2] if len(sys.argv) > 2 else "pre"
out = sys.argv[3] if len(sys.argv) > 3 else "pile.png"

view = GetActiveViewOrCreate("RenderView")
view.ViewSize = [1400, 560]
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
bar.LabelColor = [0, 0, 0]

contacts = OpenDataFile(f"{vtk_dir}/{state}/contacts.vtp")
strong = Threshold(Input=contacts)
strong.Scalars = ["CELLS", "fn"]
try:
    strong.LowerThreshold = 1e-3
    strong.UpperThreshold = 1e12
except AttributeError:
    strong.ThresholdRange = [1e-3, 1e12]
lines = Show(strong, view)
ColorBy(lines, None)
lines.AmbientColor = [0.0, 0.0, 0.0]
lines.DiffuseColor = [0.0, 0.0, 0.0]
lines.LineWidth = 1.5

ResetCamera(view)
view.CameraParallelProjection = 1
camera = view.GetActiveCamera()
camera.Zoom(1.9)
Render(view)
SaveScreenshot(out, view, ImageResolution=[1400, 560])
print(f"wrote {out}")
