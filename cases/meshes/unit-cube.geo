// Unit cube, 4 x 4 x 4 transfinite hexahedra: the same grid as the
// built-in generator's `x = y = z = {points = [0, 1], cells = [4]}`.
// Regenerate: gmsh -3 -format msh41 unit-cube.geo -o unit-cube.msh
Point(1) = {0, 0, 0};
Point(2) = {1, 0, 0};
Point(3) = {1, 1, 0};
Point(4) = {0, 1, 0};
Line(1) = {1, 2};
Line(2) = {2, 3};
Line(3) = {3, 4};
Line(4) = {4, 1};
Curve Loop(1) = {1, 2, 3, 4};
Plane Surface(1) = {1};
Transfinite Curve{1, 2, 3, 4} = 5;
Transfinite Surface{1};
Recombine Surface{1};
out[] = Extrude {0, 0, 1} { Surface{1}; Layers{4}; Recombine; };
// out[0] top (z = 1), out[1] volume, out[2..5] sides from lines 1..4.
Physical Surface("front") = {1};
Physical Surface("back") = {out[0]};
Physical Surface("bottom") = {out[2]};
Physical Surface("right") = {out[3]};
Physical Surface("top") = {out[4]};
Physical Surface("left") = {out[5]};
Physical Volume("domain") = {out[1]};
Mesh.Binary = 0;
