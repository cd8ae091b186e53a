// The reference radius R in [0, R0] of a circular island: the axis at R = 0, the edge at R0.
R0 = 250;
Point(1) = {0, 0, 0};
Point(2) = {R0, 0, 0};
Line(1) = {1, 2};
Physical Point("axis") = {1};
Physical Point("edge") = {2};
Physical Line("island") = {1};
