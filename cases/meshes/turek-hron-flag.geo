// The elastic flag of the Turek–Hron benchmark (CSM tests): length 0.35
// to x = 0.6, height 0.02 (0.19 <= y <= 0.21), clamped on the arc of the
// cylinder (centre (0.2, 0.2), radius 0.05). Structured quadrilaterals,
// NX along the flag and NY (even, so a node sits at A = (0.6, 0.2)) across.
// Regenerate: gmsh -2 -format msh41 -setnumber NX 80 -setnumber NY 8 turek-hron-flag.geo -o turek-hron-flag-80x8.msh
If (!Exists(NX))
  NX = 80;
EndIf
If (!Exists(NY))
  NY = 8;
EndIf
r = 0.05; xc = 0.2; yc = 0.2;
x0 = xc + Sqrt(r * r - 0.01 * 0.01);
Point(1) = {xc, yc, 0};
Point(2) = {x0, 0.19, 0};
Point(3) = {0.6, 0.19, 0};
Point(4) = {0.6, 0.21, 0};
Point(5) = {x0, 0.21, 0};
Line(1) = {2, 3};
Line(2) = {3, 4};
Line(3) = {4, 5};
Circle(4) = {5, 1, 2};
Curve Loop(1) = {1, 2, 3, 4};
Plane Surface(1) = {1};
Transfinite Curve{1, 3} = NX + 1;
Transfinite Curve{2, 4} = NY + 1;
Transfinite Surface{1};
Recombine Surface{1};
Physical Curve("clamped") = {4};
Physical Curve("bottom") = {1};
Physical Curve("tip") = {2};
Physical Curve("top") = {3};
Physical Surface("flag") = {1};
Mesh.Binary = 0;
