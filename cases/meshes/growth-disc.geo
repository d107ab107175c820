// Fig. 7 of Coroneo et al. (2014): a 9 x 6 mm channel (flow along x) with
// a circular biofilm of radius 0.5 mm centred at (3, 3) mm, conforming with
// the fluid on the interface. Unstructured quadrilaterals, size H at the
// disc growing to 4 H far from it; one subdivision makes every cell a
// quadrilateral (and halves all sizes).
// Regenerate: gmsh -2 -format msh41 -setnumber H 1e-4 growth-disc.geo -o growth-disc-H10.msh
If (!Exists(H))
  H = 1e-4;
EndIf
xc = 3e-3; yc = 3e-3; r = 5e-4;
Point(1) = {0, 0, 0, 4 * H};
Point(2) = {9e-3, 0, 0, 4 * H};
Point(3) = {9e-3, 6e-3, 0, 4 * H};
Point(4) = {0, 6e-3, 0, 4 * H};
Point(5) = {xc, yc, 0, H};
Point(6) = {xc + r, yc, 0, H};
Point(7) = {xc, yc + r, 0, H};
Point(8) = {xc - r, yc, 0, H};
Point(9) = {xc, yc - r, 0, H};
Line(1) = {1, 2};
Line(2) = {2, 3};
Line(3) = {3, 4};
Line(4) = {4, 1};
Circle(5) = {6, 5, 7};
Circle(6) = {7, 5, 8};
Circle(7) = {8, 5, 9};
Circle(8) = {9, 5, 6};
Curve Loop(1) = {1, 2, 3, 4};
Curve Loop(2) = {5, 6, 7, 8};
Plane Surface(1) = {1, 2};
Plane Surface(2) = {2};
Field[1] = Distance;
Field[1].CurvesList = {5, 6, 7, 8};
Field[1].NumPointsPerCurve = 200;
Field[2] = Threshold;
Field[2].InField = 1;
Field[2].SizeMin = H;
Field[2].SizeMax = 4 * H;
Field[2].DistMin = 2e-4;
Field[2].DistMax = 2e-3;
Background Field = 2;
Mesh.MeshSizeExtendFromBoundary = 0;
Mesh.MeshSizeFromPoints = 0;
Mesh.Algorithm = 6;
Mesh.RecombinationAlgorithm = 1;
Mesh.SubdivisionAlgorithm = 1;
Recombine Surface{1, 2};
Physical Curve("inlet") = {4};
Physical Curve("outlet") = {2};
Physical Curve("walls") = {1, 3};
Physical Curve("interface") = {5, 6, 7, 8};
Physical Surface("fluid") = {1};
Physical Surface("biofilm") = {2};
Mesh.Binary = 0;
