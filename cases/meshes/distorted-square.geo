// Unit square meshed with unstructured quadrilaterals (recombined
// triangles): distorted, non-affine cells for the patch test.
// Regenerate: gmsh -2 -format msh41 distorted-square.geo -o distorted-square.msh
Point(1) = {0, 0, 0, 0.15};
Point(2) = {1, 0, 0, 0.15};
Point(3) = {1, 1, 0, 0.08};
Point(4) = {0, 1, 0, 0.2};
Line(1) = {1, 2};
Line(2) = {2, 3};
Line(3) = {3, 4};
Line(4) = {4, 1};
Curve Loop(1) = {1, 2, 3, 4};
Plane Surface(1) = {1};
Recombine Surface{1};
Mesh.RecombinationAlgorithm = 1;
Mesh.SubdivisionAlgorithm = 1;
Physical Curve("bottom") = {1};
Physical Curve("right") = {2};
Physical Curve("top") = {3};
Physical Curve("left") = {4};
Physical Surface("domain") = {1};
Mesh.Binary = 0;
