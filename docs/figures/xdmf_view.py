"""docs/figures/xdmf_view.png: a run as ParaView reads it, drawn with VTK's own XDMF reader (the reader
ParaView's "XDMF Reader" is built on), offscreen.  Not a ParaView screenshot: the same data path.

    pdjax run -o plate-impact.h5 && pdjax export plate-impact.h5
    python docs/figures/xdmf_view.py plate-impact.xdmf
"""

from __future__ import annotations

import argparse
from pathlib import Path

import vtk


def _reader(path: str, frame: int):
    r = vtk.vtkXdmfReader()
    r.SetFileName(path)
    r.UpdateInformation()
    times = r.GetOutputInformation(0).Get(vtk.vtkStreamingDemandDrivenPipeline.TIME_STEPS())
    r.UpdateTimeStep(times[frame])
    grid = r.GetOutputDataObject(0)
    grid.GetPointData().SetActiveScalars("damage")
    return grid, times[frame]


def _scene(grid, t: float) -> vtk.vtkRenderer:
    lut = vtk.vtkLookupTable()
    lut.SetHueRange(0.667, 0.0)
    lut.Build()
    mapper = vtk.vtkDataSetMapper()
    mapper.SetInputData(grid)
    mapper.SetScalarRange(0.0, 1.0)
    mapper.SetLookupTable(lut)
    actor = vtk.vtkActor()
    actor.SetMapper(mapper)
    actor.GetProperty().SetPointSize(3)
    bar = vtk.vtkScalarBarActor()
    bar.SetLookupTable(lut)
    bar.SetTitle("damage")
    bar.SetNumberOfLabels(3)
    bar.GetTitleTextProperty().SetColor(0, 0, 0)
    bar.GetLabelTextProperty().SetColor(0, 0, 0)
    text = vtk.vtkTextActor()
    text.SetInput(f"t = {t * 1e6:.1f} us, seen from below (pdjax export, VTK XDMF reader)")
    text.GetTextProperty().SetColor(0, 0, 0)
    text.GetTextProperty().SetFontSize(14)
    text.SetPosition(10, 10)
    ren = vtk.vtkRenderer()
    ren.AddActor(actor)
    ren.AddViewProp(bar)
    ren.AddViewProp(text)
    ren.SetBackground(1, 1, 1)
    cam = ren.GetActiveCamera()
    cam.SetPosition(0.026, -0.05, 0.026)  # below the plate and to the side; the debris leaves the view
    cam.SetFocalPoint(0.0, -0.0015, 0.0)
    cam.SetViewUp(0, 1, 0)
    cam.SetViewAngle(30)
    ren.ResetCameraClippingRange()
    return ren


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("xdmf")
    ap.add_argument("--frame", type=int, default=-1)
    ap.add_argument("-o", "--output", default=str(Path(__file__).with_name("xdmf_view.png")))
    args = ap.parse_args()
    grid, t = _reader(args.xdmf, args.frame)
    window = vtk.vtkRenderWindow()
    window.SetOffScreenRendering(1)
    window.AddRenderer(_scene(grid, t))
    window.SetSize(720, 480)
    window.Render()
    image = vtk.vtkWindowToImageFilter()
    image.SetInput(window)
    image.Update()
    writer = vtk.vtkPNGWriter()
    writer.SetFileName(args.output)
    writer.SetInputConnection(image.GetOutputPort())
    writer.Write()
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
