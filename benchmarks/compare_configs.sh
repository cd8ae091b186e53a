#!/bin/bash
# usage: compare_configs.sh CODE_DIR OUT_DIR  — runs every config of configs/ (shortened) with CODE_DIR's cellmig
CODE=$1; OUT=$2; mkdir -p $OUT
CONFIGS=$(cd $(dirname $0)/../configs && pwd)
PY=/work/main/.venv/bin/python
declare -A END=( [disc_gradient]="1 h" [slab_strip]="2 h" [slab_strip_basal]="2 h" [membrane_strip]="2 h" )
for f in $CONFIGS/*.yaml; do
  n=$(basename $f .yaml); e=${END[$n]:-"2 h"}
  ( cd $CODE && flock /tmp/cellmig-cpu.lock env PYTHONPATH=$CODE $PY -m cellmig.cli run $f -o $OUT/$n --set "time.end=$e" --set output.fields=false -q > $OUT/$n.log 2>&1; echo "$n rc=$?" >> $OUT/done.txt )
done
