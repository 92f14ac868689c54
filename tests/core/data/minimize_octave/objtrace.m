function [f, df] = objtrace(x, kind)
% records every evaluation point; kind 1: Rosenbrock 2-D, 2: 6-D extended Rosenbrock
% with NaN where x(1) > 0.5 (the line search must bisect back), 3: 5-D convex quadratic,
% 4: a kinked 3-D function (line searches fail: the slope jumps at the kinks)
global TRACE
TRACE = [TRACE; x(:)'];
if kind == 4
  f = sum(abs(x - [0.3; -0.2; 0.1])) + 0.05*(x'*x); df = sign(x - [0.3; -0.2; 0.1]) + 0.1*x;
  return
end
if kind == 3
  A = diag([1 3 10 30 100]); A(1,2) = 0.5; A(2,1) = 0.5;
  f = 0.5*x'*A*x - sum(x); df = A*x - 1;
  return
end
n = numel(x); f = 0; df = zeros(n,1);
for i = 1:2:n
  a = x(i); b = x(i+1);
  f = f + 100*(b - a^2)^2 + (1 - a)^2;
  df(i) = -400*a*(b - a^2) - 2*(1 - a);
  df(i+1) = 200*(b - a^2);
end
if kind == 2 && x(1) > 0.5
  f = NaN;
end
