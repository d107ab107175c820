// DFG flow around a cylinder (Schäfer & Turek 1996), 2D: channel
// [0, 2.2] x [0, 0.41], cylinder centre (0.2, 0.2), radius 0.05.
// Block-structured quadrilaterals: an O-grid of four blocks between the
// cylinder and the square [0.1, 0.3]^2 (cells graded towards the wall),
// eight rectangular blocks around it, geometric coarsening downstream.
// N = cells per quarter of the cylinder (even, so that nodes sit at the
// pressure points (0.15, 0.2) and (0.25, 0.2)).
// Regenerate: gmsh -2 -format msh41 -setnumber N 32 dfg-2d.geo -o dfg-2d-N32.msh
If (!Exists(N))
  N = 32;
EndIf
xc = 0.2; yc = 0.2; r = 0.05;
H = 0.41; L = 2.2;
a = r * Sqrt(0.5);
h0 = 0.2 / N;                  // cell size on the square's sides
// Radial grading: ratio between neighbouring cells, the same geometry for every N.
qr = 1.08 ^ (32 / N);
// Downstream: the first cell is h0, ratio q over NR cells fills L - 0.3.
NR = Round(2 * N);
q = 1.05;
For k In {1 : 60}
  q = (1 + (L - 0.3) / h0 * (q - 1)) ^ (1 / NR);
EndFor
NB = Round(N / 2);             // cells over 0.1 (left column, bottom row)
NT = Round(0.55 * N);          // cells over 0.11 (top row)

Point(1) = {xc, yc, 0};
// Cylinder at 225, 315, 45, 135 degrees.
Point(2) = {xc - a, yc - a, 0};
Point(3) = {xc + a, yc - a, 0};
Point(4) = {xc + a, yc + a, 0};
Point(5) = {xc - a, yc + a, 0};
// Square corners.
Point(6) = {0.1, 0.1, 0};
Point(7) = {0.3, 0.1, 0};
Point(8) = {0.3, 0.3, 0};
Point(9) = {0.1, 0.3, 0};
// Channel boundary.
Point(10) = {0, 0, 0};
Point(11) = {0.1, 0, 0};
Point(12) = {0.3, 0, 0};
Point(13) = {L, 0, 0};
Point(14) = {L, 0.1, 0};
Point(15) = {L, 0.3, 0};
Point(16) = {L, H, 0};
Point(17) = {0.3, H, 0};
Point(18) = {0.1, H, 0};
Point(19) = {0, H, 0};
Point(20) = {0, 0.3, 0};
Point(21) = {0, 0.1, 0};

// Cylinder arcs (bottom, right, top, left).
Circle(1) = {2, 1, 3};
Circle(2) = {3, 1, 4};
Circle(3) = {4, 1, 5};
Circle(4) = {5, 1, 2};
// Radial lines, from the cylinder outwards.
Line(5) = {2, 6};
Line(6) = {3, 7};
Line(7) = {4, 8};
Line(8) = {5, 9};
// Square sides.
Line(9) = {6, 7};
Line(10) = {7, 8};
Line(11) = {9, 8};
Line(12) = {6, 9};
// Bottom row.
Line(13) = {10, 11};
Line(14) = {11, 12};
Line(15) = {12, 13};
Line(16) = {10, 21};
Line(17) = {11, 6};
Line(18) = {12, 7};
Line(19) = {13, 14};
// Middle row.
Line(20) = {21, 6};
Line(21) = {7, 14};
Line(22) = {21, 20};
Line(23) = {14, 15};
Line(24) = {20, 9};
Line(25) = {8, 15};
// Top row.
Line(26) = {20, 19};
Line(27) = {9, 18};
Line(28) = {8, 17};
Line(29) = {15, 16};
Line(30) = {19, 18};
Line(31) = {18, 17};
Line(32) = {17, 16};

Transfinite Curve{1, 2, 3, 4, 9, 10, 11, 12, 14, 31, 22, 23} = N + 1;
Transfinite Curve{5, 6, 7, 8} = N + 1 Using Progression qr;
Transfinite Curve{13, 16, 17, 18, 19, 20, 24, 30} = NB + 1;
Transfinite Curve{26, 27, 28, 29} = NT + 1;
Transfinite Curve{15, 21, 25, 32} = NR + 1 Using Progression q;

// O-grid blocks.
Curve Loop(1) = {1, 6, -9, -5};     Plane Surface(1) = {1};
Curve Loop(2) = {2, 7, -10, -6};    Plane Surface(2) = {2};
Curve Loop(3) = {3, 8, 11, -7};     Plane Surface(3) = {3};
Curve Loop(4) = {4, 5, 12, -8};     Plane Surface(4) = {4};
// Rectangular blocks.
Curve Loop(5) = {13, 17, -20, -16};   Plane Surface(5) = {5};
Curve Loop(6) = {14, 18, -9, -17};    Plane Surface(6) = {6};
Curve Loop(7) = {15, 19, -21, -18};   Plane Surface(7) = {7};
Curve Loop(8) = {20, 12, -24, -22};   Plane Surface(8) = {8};
Curve Loop(9) = {21, 23, -25, -10};   Plane Surface(9) = {9};
Curve Loop(10) = {24, 27, -30, -26};  Plane Surface(10) = {10};
Curve Loop(11) = {-11, 27, 31, -28};  Plane Surface(11) = {11};
Curve Loop(12) = {25, 29, -32, -28};  Plane Surface(12) = {12};

Transfinite Surface{1} = {2, 3, 7, 6};
Transfinite Surface{2} = {3, 4, 8, 7};
Transfinite Surface{3} = {4, 5, 9, 8};
Transfinite Surface{4} = {5, 2, 6, 9};
Transfinite Surface{5} = {10, 11, 6, 21};
Transfinite Surface{6} = {11, 12, 7, 6};
Transfinite Surface{7} = {12, 13, 14, 7};
Transfinite Surface{8} = {21, 6, 9, 20};
Transfinite Surface{9} = {7, 14, 15, 8};
Transfinite Surface{10} = {20, 9, 18, 19};
Transfinite Surface{11} = {9, 8, 17, 18};
Transfinite Surface{12} = {8, 15, 16, 17};
Recombine Surface{1:12};

Physical Curve("inlet") = {16, 22, 26};
Physical Curve("outlet") = {19, 23, 29};
Physical Curve("walls") = {13, 14, 15, 30, 31, 32};
Physical Curve("cylinder") = {1, 2, 3, 4};
Physical Surface("fluid") = {1:12};
Mesh.Binary = 0;
