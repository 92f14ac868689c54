% The reference evaluation sequences of tests/core/test_minimize.py: the PILCO toolbox's
% optimiser (util/minimize.m of UCL-SML/pilco-matlab, with the cart-pole set-up's
% p.MFEPLS = 30 and its default method, BFGS) on the objectives of objtrace.m.
% Run with minimize.m beside this file and objtrace.m:  octave --no-gui --eval mkref
% (writes trace.json; Octave 7.3.0 made the one in this directory).
global TRACE
cases = {struct('kind', 1, 'x0', [-1.2; 1], 'len', 25), ...
         struct('kind', 2, 'x0', [-1.2; 1; 0.5; -0.5; 2; 2], 'len', 30), ...
         struct('kind', 3, 'x0', [1; -1; 2; 0.5; -2], 'len', 12), ...
         struct('kind', 4, 'x0', [1.3; -0.7; 2.1], 'len', 40)};
fid = fopen('trace.json', 'w');
fprintf(fid, '[');
for c = 1:numel(cases)
  TRACE = [];
  k = cases{c};
  p.length = k.len; p.MFEPLS = 30; p.verbosity = 0;
  [x, fX, i] = minimize(k.x0, 'objtrace', p, k.kind);
  if c > 1, fprintf(fid, ','); end
  fprintf(fid, '{"kind": %d, "x0": [%s], "length": %d, "line_searches": %d, "x": [%s], "f": %.17g, "points": [', ...
          k.kind, strjoin(arrayfun(@(v) sprintf('%.17g', v), k.x0', 'UniformOutput', false), ', '), k.len, i, ...
          strjoin(arrayfun(@(v) sprintf('%.17g', v), x', 'UniformOutput', false), ', '), fX(end));
  for r = 1:size(TRACE, 1)
    if r > 1, fprintf(fid, ', '); end
    fprintf(fid, '[%s]', strjoin(arrayfun(@(v) sprintf('%.17g', v), TRACE(r,:), 'UniformOutput', false), ', '));
  end
  fprintf(fid, ']}');
end
fprintf(fid, ']\n');
fclose(fid);
