// Turek & Hron (2006) FSI tests: the CFD geometry (channel [0, 2.5] x
// [0, 0.41], cylinder centre (0.2, 0.2), radius 0.05) with the flag
// (0.35 x 0.02, right end at x = 0.6, 0.19 <= y <= 0.21) as a second
// region, conforming with the fluid on the interface. Fluid: unstructured
// quadrilaterals refined at the obstacle; flag: structured. One
// subdivision makes every cell a quadrilateral (and halves all sizes).
// H = fluid cell size at the obstacle before the subdivision; Hflag (default
// H) = cell size in the flag and along its interface: bilinear cells lock
// in bending, so the flag needs finer cells than the flow around it.
// Regenerate: gmsh -2 -format msh41 -setnumber H 0.008 turek-hron-fsi.geo -o turek-hron-fsi-H8.msh
// (H = 0.016, 0.008, 0.004, 0.002: turek-hron-fsi-H16/-H8/-H4/-H2.msh;
// -setnumber H 0.008 -setnumber Hflag 0.004: turek-hron-fsi-H8-F4.msh)
If (!Exists(H))
  H = 0.008;
EndIf
If (!Exists(Hflag))
  Hflag = H;
EndIf
xc = 0.2; yc = 0.2; r = 0.05;
x0 = xc + Sqrt(r * r - 0.01 * 0.01);
Hfar = 10 * H;
NX = Round(0.35 / Hflag);
NY = 2 * Round(0.01 / Hflag + 0.5);   // even: a node at A = (0.6, 0.2) after subdivision
Point(1) = {0, 0, 0, Hfar};
Point(2) = {2.5, 0, 0, Hfar};
Point(3) = {2.5, 0.41, 0, Hfar};
Point(4) = {0, 0.41, 0, Hfar};
Point(5) = {xc, yc, 0};
Point(6) = {x0, 0.21, 0, Hflag};
Point(7) = {xc, yc + r, 0, H};
Point(8) = {xc - r, yc, 0, H};
Point(9) = {xc, yc - r, 0, H};
Point(10) = {x0, 0.19, 0, Hflag};
Point(11) = {0.6, 0.19, 0, Hflag};
Point(12) = {0.6, 0.21, 0, Hflag};
Line(1) = {1, 2};
Line(2) = {2, 3};
Line(3) = {3, 4};
Line(4) = {4, 1};
Circle(5) = {6, 5, 7};
Circle(6) = {7, 5, 8};
Circle(7) = {8, 5, 9};
Circle(8) = {9, 5, 10};
Line(9) = {10, 11};
Line(10) = {11, 12};
Line(11) = {12, 6};
Circle(12) = {10, 5, 6};
Curve Loop(1) = {1, 2, 3, 4};
Curve Loop(2) = {5, 6, 7, 8, 9, 10, 11};
Plane Surface(1) = {1, 2};
Curve Loop(3) = {9, 10, 11, -12};
Plane Surface(2) = {3};
Transfinite Curve{9, 11} = NX + 1;
Transfinite Curve{10, 12} = NY + 1;
Transfinite Surface{2} = {10, 11, 12, 6};
Field[1] = Distance;
Field[1].CurvesList = {5, 6, 7, 8, 9, 10, 11};
Field[1].NumPointsPerCurve = 200;
Field[2] = Threshold;
Field[2].InField = 1;
Field[2].SizeMin = H;
Field[2].SizeMax = Hfar;
Field[2].DistMin = 0.01;
Field[2].DistMax = 0.4;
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
Physical Curve("cylinder") = {5, 6, 7, 8};
Physical Curve("interface") = {9, 10, 11};
Physical Curve("clamped") = {12};
Physical Surface("fluid") = {1};
Physical Surface("flag") = {2};
Mesh.Binary = 0;
