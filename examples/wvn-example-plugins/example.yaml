# The offline preset with this distribution's subsampler and score:
#   wvn run examples/wvn-example-plugins/example.yaml --recording rec --out run
extends: offline
subsampler: {name: grid, params: {cells: 12}}
score: {name: slip, params: {scale: 0.3}}
