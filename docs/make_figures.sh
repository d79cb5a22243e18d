#!/bin/sh
# Regenerate the pictures of docs/img/ with `crankpress plot` from the tutorial's recordings
# (docs/tutorial.md): `make figures`, or `sh docs/make_figures.sh` from the repository root.
# A recording or model of the tutorial that is missing is made first by the tutorial's own
# command; existing ones are used as they are. CRANKPRESS names the command (default .venv/bin/crankpress).
set -eu
cd "$(dirname "$0")/.."
CP=${CRANKPRESS:-.venv/bin/crankpress}
R=recordings
IMG=docs/img

# make FILE with the rest of the line unless it exists
need() {
    file=$1
    shift
    if [ ! -e "$file" ]; then
        echo "+ crankpress $*"
        "$CP" "$@"
    fi
}

need $R/coastdown.mcap record --coast-down -o $R/coastdown.mcap -q
need $R/encoder.json calibrate $R/coastdown.mcap -o $R/encoder.json
need $R/nominal.mcap record --rpm 1000 --load 10 --cycles 200 -o $R/nominal.mcap -q
need $R/nominal_processed.mcap process $R/nominal.mcap --encoder $R/encoder.json -o $R/nominal_processed.mcap -q
need models/nominal_va.json train $R/nominal_processed.mcap --epochs 200 -o models/nominal_va -q
need $R/nominal_pred.mcap predict --model models/nominal_va.json $R/nominal_processed.mcap -o $R/nominal_pred.mcap

mkdir -p $IMG
plot() {
    "$CP" plot "$@" --overwrite
}
plot $R/encoder.json -o $IMG/calibration.png
plot $R/nominal.mcap -o $IMG/speed_raw.png
plot $R/nominal_processed.mcap --what pressure --cycle 20 -o $IMG/pressure.png
plot $R/nominal_processed.mcap --what pv --cycle 20 -o $IMG/pv.png
plot $R/nominal_processed.mcap --what cycles -o $IMG/cycles.png
plot $R/nominal_processed.mcap --what heat-release --cycle 20 --count 3 --cylinder 1 -o $IMG/heat_release.png
plot $R/nominal_processed.mcap --what dp-dtheta --cycle 20 -o $IMG/dp_dtheta.png
plot $R/nominal_processed.mcap --what scatter -o $IMG/scatter.png
# cycle 180: one the model neither trained nor validated on (docs/tutorial.md, section 4)
plot $R/nominal_pred.mcap --what reconstruction --cycle 180 -o $IMG/reconstruction.png
# the campaign table's example (docs/batch.md, "The campaign table") on a simulated campaign
${PYTHON:-.venv/bin/python} docs/campaign_figure.py -o $IMG/campaign_pmax_mfb50.png
