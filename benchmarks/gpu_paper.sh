#!/usr/bin/env bash
# The paper-scale GPU runs of BENCHMARKS.md, in stages with deadlines, for the device
# tool (one call = one stage list; at most 10 minutes a call). Usage, on the device:
#
#   bash benchmarks/gpu_paper.sh learn   # statespace + learn (paper presets)
#   bash benchmarks/gpu_paper.sh sweep   # the paper sweep on runs/gpu/learn
#   bash benchmarks/gpu_paper.sh bench   # reliability, bench_sim in both floats, scaling
#   bash benchmarks/gpu_paper.sh short   # all of it cut to one call: pipe, a short
#                                    # learn, a 3-iteration one-seed sweep
#   bash benchmarks/gpu_paper.sh levers  # MJX step breakdown and cost levers, each
#                                    # with the stand-up's goal rate
#   bash benchmarks/gpu_paper.sh profile # its 5-minute form (breakdown, 2 variants)
#   bash benchmarks/gpu_paper.sh stream  # the paper pipe on MuJoCo C (host cores) and
#                                    # on MJX streamed; one learning batch
#                                    # streamed and in lockstep (same seeds)
#   bash benchmarks/gpu_paper.sh stream1 # its 6-minute form: the pipe on the cores,
#                                    # one learning batch on MJX and on MuJoCo C
#   bash benchmarks/gpu_paper.sh paper   # pipe, learn, sweep on MuJoCo C + GPU,
#                                    # going on from the last call (resumable;
#                                    # PRESET=tiny tries it on a CPU in a minute)
#   bash benchmarks/gpu_paper.sh hybrid  # the paper pipe on the host's cores, then
#                                    # learning batches on --backend hybrid and
#                                    # the same batches on MuJoCo C alone (peer)
#   bash benchmarks/gpu_paper.sh hybridscan # the hybrid's halves against the C
#                                    # half's robots and threads (bench_hybrid)
#   bash benchmarks/gpu_paper.sh verify  # a sweep iteration's check and repair, from
#                                    # the counts, batched and one by one, paper
#                                    # size (issue 12, item 4)
#   bash benchmarks/gpu_paper.sh matvec  # 9 scenarios' batched check + repair in
#                                    # the ELL and COO layouts, then the repair
#                                    # sweep's mat-vec in four layouts
#                                    # (benchmarks/matvec_layouts.py)
#   bash benchmarks/gpu_paper.sh timestep # the paper pipe and a learning batch
#                                    # at 5 ms and 2 ms physics steps (MuJoCo C),
#                                    # the stand-up on 1,024 robots at both
#   bash benchmarks/gpu_paper.sh repro   # one seed twice: the same run? and the
#                                    # hybrid's MJX half with --slots
#   bash benchmarks/gpu_paper.sh standup # the stand-up on 1,024 robots (MJX in both
#                                    # floats, MuJoCo C on the cores) and the
#                                    # sequence search on the host's cores
#
# The paper pipe alone took about 245 s on an H100 (BENCHMARKS.md), so `learn` and
# `sweep` are two calls: make the second within the machine's 30 s idle time, or
# `sweep` learns a short run first.
# Every stage logs to $OUT/log.txt; its JSON and the run's small files are packed
# into $OUT/results.tar.gz at the end (also after a stage ran out of time), with
# issue 12's table of each number against its target in $OUT/table.md, and what a
# later call on another machine can go on from in $OUT/resume.tar (the pipe, the
# learning checkpoint compressed, the sweep's; benchmarks/gpu_resume.py): copy it
# to runs/resume.tar here and carry that path (with $OUT/jax_cache.tar, JAX's
# compilation cache, as runs/jax_cache.tar; never runs/gpu itself, which would
# replace a warm machine's newer state); it is unpacked at the start without
# overwriting anything. The run directory runs/gpu stays on a warm machine.
set -u
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT" runs/gpu
START=$(date +%s)
LIMIT=${LIMIT:-575}
export PYTHONUNBUFFERED=1
# Other processes on the GPU (e.g. MuJoCo C workers that import JAX) must not
# find it preallocated.
export XLA_PYTHON_CLIENT_PREALLOCATE=false
# JAX's persistent compilation cache in the run directory: a second call on the
# same warm machine (learn, then sweep) reuses the programs the first compiled.
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-$PWD/runs/gpu/jax_cache}
export JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=${JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS:-1}
# Without XLA's own caches in it: their directories (inside the cache's) enter
# the compile options and so every key, and a cache carried to another checkout
# or machine would then never hit (seen on the VM: the same program, two
# directories, two keys; with `none`, one).
export JAX_PERSISTENT_CACHE_ENABLE_XLA_CACHES=${JAX_PERSISTENT_CACHE_ENABLE_XLA_CACHES:-none}
# The device has JAX but not MuJoCo: carry .whl_sim with the Python 3.12 wheels of
# mujoco, mujoco-mjx and trimesh (MJX imports it), fetched here by
#   pip download --no-deps --only-binary=:all: --python-version 3.12 \
#     --implementation cp --platform manylinux_2_28_x86_64 -d .whl_sim \
#     mujoco==3.17.0 mujoco-mjx==3.17.0 trimesh
if [ -d .whl_sim ] && ! python3 -c "import mujoco.mjx" 2>/dev/null; then
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir \
    --upgrade --target /tmp/site .whl_sim/*.whl || exit 1
fi
export PYTHONPATH=/tmp/site:$PWD
# One line and no stage run when MuJoCo or MJX cannot be imported (a missing
# wheel), instead of every stage failing on it.
if ! err=$(python3 -c "import mujoco.mjx" 2>&1); then
  echo "gpu_paper.sh: cannot import mujoco.mjx: ${err##*$'\n'}" | tee -a "$OUT/log.txt"
  exit 2
fi
# TIMESTEP=0.005 runs every mjx-standup command with that physics step (an
# option, docs/PROTOCOL.md row 17: about 2x less physics, the stand-up as
# reliable); a run keeps the step its pipe was made with.
# THREADS=N: MuJoCo C's threads (--threads; default one per core), e.g. to leave
# cores to the hybrid's JAX steps on the CPU device.
# DETERMINISTIC=1: every command with --deterministic (XLA's deterministic GPU
# ops: one seed, one run, bit for bit; MJX about 1.5x slower).
# MJX_TAIL=FRACTION: --mjx-tail (under hybrid, the MJX half's last robots finish
# their episodes on MuJoCo C once at most that fraction of them still play).
MJX="python3 -m mjx_standup.cli${TIMESTEP:+ --timestep $TIMESTEP}${DTYPE:+ --dtype $DTYPE}${MJX_SHARE:+ --mjx-share $MJX_SHARE}${MJX_TAIL:+ --mjx-tail $MJX_TAIL}${THREADS:+ --threads $THREADS}${DETERMINISTIC:+ --deterministic}"
log() { echo "[$(($(date +%s) - START)) s] $*" | tee -a "$OUT/log.txt"; }

# stage NAME SECONDS CMD...: run CMD with at most SECONDS (and never past LIMIT).
stage() {
  local name=$1 want=$2
  shift 2
  local left=$((LIMIT - ($(date +%s) - START) - 15))
  local t=$((want < left ? want : left))
  if [ "$t" -lt 20 ]; then
    log "skip $name: no time left"
    return
  fi
  log "start $name (at most $t s): $*"
  local t0=$(date +%s)
  timeout -s INT -k 10 "$t" "$@" >>"$OUT/log.txt" 2>&1
  log "end $name: rc $? after $(($(date +%s) - t0)) s"
}

# The flag that continues what a call cut off left in a run directory (on a
# machine that stayed warm): a statespace's parts, a learning run's checkpoint.
pipe_resume() { [ -f "$1/pipe_parts.npz" ] && echo --resume; }
learn_resume() { [ -f "$1/checkpoint.npz" ] && echo --resume; }
sweep_resume() { [ -f "$1/monitor/checkpoint.npz" ] && echo --resume; }
# Whether the learning run in $1 is complete: every batch its config.json names
# in its metrics (no JAX imported to find out).
P=${PRESET:-paper}
learned() {
  python3 - "$1" <<'PY' 2>/dev/null
import json, sys
learn = json.load(open(f"{sys.argv[1]}/config.json"))["learn"]
with open(f"{sys.argv[1]}/metrics.jsonl") as f:
    done = sum(1 for x in f if x.strip())
sys.exit(done < -(-learn["episodes"] // learn["batch"]))
PY
}

# peer DIR BACKEND SECONDS: two learning batches (8,192 episodes) on BACKEND
# alone, on the pipe of runs/gpu/learn and its seed, in runs/gpu/DIR (none for
# SECONDS 0): the same-machine peer of the main learning run's numbers. A peer
# cut short goes on from its checkpoint in the next call; a finished one is not
# run again. On MuJoCo C at the paper's scale it needs about 90 s (start, warm
# start, two batches of 4,096 at ~23 s on an H100 host's 16 cores).
peer() {
  local dir=runs/gpu/$1
  if [ "$3" -gt 0 ] && ! learned "$dir" && [ -f runs/gpu/learn/states.npz ]; then
    mkdir -p "$dir"
    [ -f "$dir/states.npz" ] ||
      cp runs/gpu/learn/states.npz runs/gpu/learn/config.json "$dir/"
    stage "$1" "$3" $MJX --backend "$2" learn --preset $P --episodes 8192 \
      --checkpoint-every 1 --out "$dir" --json $(learn_resume "$dir")
  fi
}

pack() {
  log "pack"
  # Issue 12's table from whatever this machine's runs left, each row against
  # its target (benchmarks/paper_table.py).
  python3 -m benchmarks.paper_table runs/gpu --out runs/gpu/table.json \
    >"$OUT/table.md" 2>>"$OUT/log.txt"
  tar -czf "$OUT/results.tar.gz" --exclude='*.npy' --exclude='counts.npz' --exclude=jax_cache \
    --exclude='checkpoint.npz' --exclude='states.npz' -C runs gpu 2>/dev/null
  # What a call on another machine can go on from (≤ 15 MiB; what does not fit
  # is named in the log). Copy it to runs/resume.tar here and carry that.
  python3 -m benchmarks.gpu_resume pack runs/gpu "$OUT/resume.tar" 2>>"$OUT/log.txt"
  # JAX's compilation cache (the MJX learning program alone takes 55-80 s to
  # compile on a fresh GPU host), for the next machine of the same GPU kind:
  # copy it to runs/jax_cache.tar here and carry that too. Its entries are keyed
  # by the program, the compile options, JAX's version and the device kind; a
  # program whose key is not there compiles anew, so carrying it changes no
  # result.
  if [ -d runs/gpu/jax_cache ] &&
    [ "$(du -sb runs/gpu/jax_cache | cut -f1)" -lt 15000000 ]; then
    tar -cf "$OUT/jax_cache.tar" -C runs/gpu jax_cache
  else
    log "jax_cache not packed (missing or over 15 MB)"
  fi
}
trap pack EXIT
# A fresh machine goes on from the carried state of an earlier call.
# RESUME=pipe restores only its pipes, so that learning starts anew on a carried
# pipe (to time a first batch with a carried compilation cache, say).
if [ -f runs/resume.tar ]; then
  python3 -m benchmarks.gpu_resume unpack runs/resume.tar runs/gpu \
    $([ "${RESUME:-}" = pipe ] && echo --pipe-only) 2>&1 | tee -a "$OUT/log.txt"
fi
# ... and a carried compilation cache (never over the machine's own entries).
if [ -f runs/jax_cache.tar ]; then
  tar -xf runs/jax_cache.tar -C runs/gpu --skip-old-files &&
    log "jax_cache: $(ls runs/gpu/jax_cache | wc -l) entries after runs/jax_cache.tar"
fi

nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv >>"$OUT/log.txt"
python3 -c "import jax, mujoco; print('jax', jax.__version__, jax.devices(), \
'mujoco', mujoco.__version__)" >>"$OUT/log.txt" 2>&1

# variant DIR SECONDS EPISODES OPTIONS [ARG...]: a learning run of EPISODES on
# the pipe of runs/gpu/learn, in runs/gpu/DIR, on LEARN_BACKEND (default
# hybrid), with the global OPTIONS (e.g. "--deterministic"; "" for none) and
# ARGs after `learn`; a finished one is not run again.
variant() {
  local dir=runs/gpu/$1 secs=$2 episodes=$3 opts=$4
  shift 4
  learned "$dir" && return
  mkdir -p "$dir"
  [ -f "$dir/states.npz" ] ||
    cp runs/gpu/learn/states.npz runs/gpu/learn/config.json "$dir/"
  # shellcheck disable=SC2086
  stage "${dir#runs/gpu/}" "$secs" $MJX $opts --backend "${LEARN_BACKEND:-hybrid}" \
    learn --preset $P --episodes "$episodes" --out "$dir" --json "$@"
}

case ${1:-learn} in
learn)
  [ -f runs/gpu/learn/states.npz ] || stage statespace 330 $MJX statespace \
    --preset paper --out runs/gpu/learn --json $(pipe_resume runs/gpu/learn)
  stage learn 600 $MJX learn --preset paper --checkpoint-every 2 \
    --out runs/gpu/learn --json $(learn_resume runs/gpu/learn)
  ;;
bench)
  stage reliability 90 python3 -m benchmarks.standup_reliability --robots 1024 \
    --threads 16 --out runs/gpu/reliability.json
  for p in float64 float32; do
    stage bench_sim_$p 150 python3 -m benchmarks.bench_sim --batch 1024,8192 \
      --threads 16 --dtype $p --out runs/gpu/bench_sim_$p.json
  done
  stage scaling 150 python3 -m benchmarks.bench_scaling --devices 1,2,4,8 \
    --batch 4096 --out runs/gpu/scaling.json
  ;;
timestep)
  # The physics step as a cost lever (benchmarks/bench_timestep.py), with the
  # stand-up's reliability at both steps as its check.
  for v in f32-dt5 ""; do
    stage reliability${v:+_$v} 90 python3 -m benchmarks.standup_reliability \
      --robots 1024 --backends mujoco --threads 16 ${v:+--variant $v} \
      --out runs/gpu/reliability_c${v:+_$v}.json
  done
  stage timestep $((LIMIT - 150)) python3 -m benchmarks.bench_timestep --preset $P \
    --timesteps 0.005,0.002 --batches 2 --out runs/gpu/timestep.json
  ;;
standup)
  stage reliability64 240 python3 -m benchmarks.standup_reliability --robots 1024 \
    --threads 16 --out runs/gpu/reliability_float64.json
  stage reliability32 150 python3 -m benchmarks.standup_reliability --robots 1024 \
    --backends mjx --dtype float32 --out runs/gpu/reliability_float32.json
  stage search 150 python3 -m benchmarks.search_standup --robots 32 --verify 256 \
    --finishes 60 --processes 16 --out runs/gpu/search.json
  ;;
levers)
  # Issue 12, items 1-2: where an MJX step's time goes and what each lever buys,
  # with the MuJoCo C backend on the host's cores as the peer in the same call.
  stage c_peer 60 python3 -m benchmarks.bench_sim --batch 4096 --backends mujoco \
    --threads 16 --out runs/gpu/c4096.json
  stage levers 480 python3 -m benchmarks.gpu_levers --batch 4096 \
    --breakdown-batch 8192 --budget 430 --out runs/gpu/levers.jsonl
  ;;
profile)
  # The short form of `levers` for a call of about 5 minutes: the MJX step
  # breakdown, float32 as it is, with 2 solver iterations (the lever that keeps
  # the stand-up on MuJoCo C, BENCHMARKS.md) and with both old levers; the C peer.
  # VARIANTS=a,b,... times other variants (benchmarks/gpu_levers.py), and
  # BREAKDOWN=0 leaves the breakdown out (its compiles take about 70 s); BATCH
  # sets the variants' robots (4,096); COLLISION=N times each collision function
  # alone on N robots first.
  stage c_peer 45 python3 -m benchmarks.bench_sim --batch 4096 --backends mujoco \
    --threads 16 --out runs/gpu/c4096.json
  stage levers $((LIMIT - 90)) python3 -m benchmarks.gpu_levers --batch ${BATCH:-4096} \
    --breakdown-batch 8192 --budget $((LIMIT - 150)) \
    --variants ${VARIANTS:-f32,f32-solver2,f32-both} \
    $([ "${BREAKDOWN:-1}" = 0 ] && echo --no-breakdown) \
    $([ -n "${COLLISION:-}" ] && echo --collision-groups-batch "$COLLISION") \
    --out runs/gpu/levers.jsonl
  ;;
stream)
  # Issue 12, item 3: no lockstep. The pipe on the host's cores gives the states.
  stage pipe_c 150 $MJX --backend mujoco statespace --preset paper \
    --out runs/gpu/learn --json
  mkdir -p runs/gpu/lock && cp runs/gpu/learn/states.npz runs/gpu/learn/config.json \
    runs/gpu/lock/ 2>/dev/null
  stage learn_stream 170 $MJX --backend mjx learn --preset paper --episodes 8192 \
    --checkpoint-every 1 --out runs/gpu/learn --json
  stage learn_lockstep 150 $MJX --backend mjx learn --preset paper --episodes 4096 \
    --lockstep --checkpoint-every 1 --out runs/gpu/lock --json
  stage pipe_mjx 150 $MJX --backend mjx statespace --preset paper \
    --out runs/gpu/pipe_mjx --json
  ;;
stream1)
  # The short form of `stream` for a call of about 6 minutes: the pipe on the
  # host's cores, one learning batch streamed on MJX, the same batch on MuJoCo C
  # over the host's cores (the peer, same seed, in its own run directory).
  [ -f runs/gpu/learn/states.npz ] || stage pipe_c 120 $MJX --backend mujoco \
    statespace --preset paper --out runs/gpu/learn --json $(pipe_resume runs/gpu/learn)
  mkdir -p runs/gpu/learn_c && cp runs/gpu/learn/states.npz runs/gpu/learn/config.json \
    runs/gpu/learn_c/ 2>/dev/null
  stage learn_stream 240 $MJX --backend mjx learn --preset paper --episodes 4096 \
    --checkpoint-every 1 --out runs/gpu/learn --json
  stage learn_c 150 $MJX --backend mujoco learn --preset paper --episodes 4096 \
    --checkpoint-every 1 --out runs/gpu/learn_c --json
  ;;
hybrid)
  # MJX and MuJoCo C at once on every learning batch (docs/NUMERICS.md) against
  # MuJoCo C alone on the same pipe and seed; each hybrid batch's line in
  # metrics.jsonl has both halves' seconds (`split`). A carried runs/resume.tar
  # with a pipe saves playing it. TIMESTEP=0.005 DTYPE=float32 as the paper runs.
  [ -f runs/gpu/learn/states.npz ] || stage pipe_c 150 $MJX --backend mujoco \
    statespace --preset $P --out runs/gpu/learn --json $(pipe_resume runs/gpu/learn)
  mkdir -p runs/gpu/learn_c && cp runs/gpu/learn/states.npz runs/gpu/learn/config.json \
    runs/gpu/learn_c/ 2>/dev/null
  stage learn_hybrid $((LIMIT * 60 / 100)) $MJX --backend hybrid learn --preset $P \
    --episodes ${EPISODES:-16384} --checkpoint-every 1 --out runs/gpu/learn --json \
    $(learn_resume runs/gpu/learn)
  stage learn_c $((LIMIT * 30 / 100)) $MJX --backend mujoco learn --preset $P \
    --episodes ${EPISODES:-16384} --checkpoint-every 1 --out runs/gpu/learn_c --json \
    $(learn_resume runs/gpu/learn_c)
  ;;
hybridscan)
  # Why the hybrid's C half did not shrink with its robots (BENCHMARKS.md,
  # 2026-12-21; answered since by the split's physics seconds, kept for a
  # share-by-threads scan): MJX fixed at 2,458 robots beside MuJoCo C on
  # 1,229-2,048 robots over 16 and 12 threads, then the same C robots alone, one
  # process
  # (benchmarks/bench_hybrid.py). A carried runs/resume.tar with a pipe saves
  # playing it.
  [ -f runs/gpu/learn/states.npz ] || stage pipe_c 150 $MJX --backend mujoco \
    statespace --preset $P --out runs/gpu/learn --json $(pipe_resume runs/gpu/learn)
  stage hybridscan $LIMIT python3 -m benchmarks.bench_hybrid --run runs/gpu/learn \
    --preset $P --mjx-robots ${MJX_ROBOTS:-2458} \
    --c-robots ${C_ROBOTS:-1229,1638,2048} --threads ${SCAN_THREADS:-16,12} \
    --out runs/gpu/hybridscan.json
  cp runs/gpu/hybridscan.json "$OUT/" 2>/dev/null
  ;;
verify)
  # Issue 12, item 4: one sweep iteration's check and repair at paper size
  # (54,268 states) from σ and the counts: 27 scenarios batched with their models
  # built on the device, then one of them alone on the host's model (the JSON is
  # rewritten after each run, so a stage cut short keeps the batched numbers).
  n=${VERIFY_SCENARIOS:-27}
  stage sweepverify$n $LIMIT python3 -m benchmarks.bench_sweep_verify \
    --states 54268 --scenarios $n --one-by-one 1 --out runs/gpu/sweep_verify_$n.json
  ;;
matvec)
  # Issue 12, item 4: the batched check + repair of 9 scenarios at paper size
  # in the ELL layout (verify's default) and in COO (the A/B), then the repair
  # sweep's mat-vec in four layouts (9 models under vmap).
  stage sweepverify9 330 python3 -m benchmarks.bench_sweep_verify \
    --states 54268 --scenarios 9 --one-by-one 0 --layout ell coo \
    --out runs/gpu/sweep_verify_9.json
  stage matvec 120 python3 -m benchmarks.matvec_layouts --out runs/gpu/matvec_layouts.json
  stage matvecpipe 150 python3 -m benchmarks.matvec_layouts --pipe \
    --out runs/gpu/matvec_layouts_pipe.json
  cp runs/gpu/matvec_layouts*.json "$OUT/" 2>/dev/null
  ;;
sweep)
  if [ ! -f runs/gpu/learn/q.npy ]; then
    log "no learned run on this machine: learning a short one first"
    stage statespace 330 $MJX statespace --preset paper --out runs/gpu/learn --json
    stage learn 100 $MJX learn --preset paper --episodes 16384 --checkpoint-every 1 \
      --out runs/gpu/learn --json
  fi
  stage sweep 560 $MJX sweep --preset paper --run runs/gpu/learn \
    --out runs/gpu/sweep $(sweep_resume runs/gpu/sweep)
  ;;
paper)
  # The whole paper pipeline with the physics on MuJoCo C over the host's cores
  # and Q, the counts and verify on the GPU (the default), or learning on both
  # at once (with MJX_TAIL=0.0625, the default: 386 s from nothing on a fresh
  # H100 host, learning 260 s, 2026-12-22): TIMESTEP=0.005 DTYPE=float32
  # LEARN_BACKEND=hybrid MJX_SHARE=0.5 ran
  # it all in one call of 355 s on an H200 host (2026-12-21, evening: the pipe
  # 34 s, learning 250 s at 429 episodes/s, the sweep 60 s; MJX alone learned
  # 381 episodes/s there, MuJoCo C alone 250: BENCHMARKS.md),
  # resumable across calls: each call goes on from what the last
  # left in runs/gpu (a warm machine) or in a carried runs/resume.tar (a new one):
  # the pipe, then 100K learning episodes, then the sweep. LEARN_BACKEND=hybrid
  # learns on MJX and MuJoCo C at once (--mjx-share, default 0.5: MJX_SHARE);
  # DTYPE=float32 sets --dtype. MJX_PEER=SECONDS first times two MJX learning
  # batches on the same pipe and seed (runs/gpu/learn_mjx), the peer of the C
  # learning numbers; C_PEER=SECONDS two on MuJoCo C alone (runs/gpu/learn_cpeer),
  # the peer of a LEARN_BACKEND=hybrid run. Leave LIMIT ≥ 60 s under the call's
  # timeout: the end packs the results and resume.tar (a paper sweep's σ tables
  # take about 30 s to compress, started within the first 30 s).
  [ -f runs/gpu/learn/states.npz ] || stage pipe_c 150 $MJX --backend mujoco \
    statespace --preset $P --out runs/gpu/learn --json $(pipe_resume runs/gpu/learn)
  peer learn_mjx mjx "${MJX_PEER:-0}"
  peer learn_cpeer mujoco "${C_PEER:-0}"
  learned runs/gpu/learn || stage learn_${LEARN_BACKEND:-mujoco} 600 $MJX \
    --backend ${LEARN_BACKEND:-mujoco} learn \
    --preset $P --checkpoint-every 1 --out runs/gpu/learn --json \
    $(learn_resume runs/gpu/learn)
  learned runs/gpu/learn && stage sweep 600 $MJX --backend mujoco sweep \
    --preset $P --run runs/gpu/learn --out runs/gpu/sweep \
    $(sweep_resume runs/gpu/sweep)
  ;;
repro)
  # Whether one seed gives one learning run on this machine, and what --slots
  # buys the MJX half of a hybrid batch (issue 12): on the pipe of
  # runs/gpu/learn (made here, or carried with RESUME=pipe), REPRO_EPISODES
  # (8,192) episodes twice (rep_a, rep_b), SLOTS_EPISODES (24,576) with the MJX
  # robots one an episode (slots_0) and streamed through SLOTS (1,024) robots,
  # then REPRO_EPISODES twice more under --deterministic (XLA's deterministic
  # GPU ops; det_a, det_b); $OUT/same_run.jsonl compares each pair bit for bit
  # (benchmarks/same_run.py). 387.5 s on an H100 host with the carried
  # compilation cache of a paper call and SLOTS_EPISODES=32768 (2026-12-22,
  # BENCHMARKS.md).
  [ -f runs/gpu/learn/states.npz ] || stage pipe_c 150 $MJX --backend mujoco \
    statespace --preset $P --out runs/gpu/learn --json $(pipe_resume runs/gpu/learn)
  E=${REPRO_EPISODES:-8192}
  variant rep_a 120 "$E" ""
  variant rep_b 120 "$E" ""
  variant slots_0 150 "${SLOTS_EPISODES:-24576}" ""
  variant "slots_${SLOTS:-1024}" 200 "${SLOTS_EPISODES:-24576}" "" --slots "${SLOTS:-1024}"
  variant det_a 150 "$E" --deterministic
  variant det_b 100 "$E" --deterministic
  for pair in "rep_a rep_b" "det_a det_b"; do
    set -- $pair
    python3 -m benchmarks.same_run "runs/gpu/$1" "runs/gpu/$2" 2>&1 |
      tee -a "$OUT/log.txt" >>"$OUT/same_run.jsonl"
  done
  ;;
short)
  # Shares of LIMIT: pipe 30 %, learn 24 %, sweep 33 %, reliability 13 %.
  stage statespace $((LIMIT * 30 / 100)) $MJX statespace --preset paper \
    --out runs/gpu/learn --json
  stage learn $((LIMIT * 24 / 100)) $MJX learn --preset paper --checkpoint-every 1 \
    --out runs/gpu/learn --json
  stage sweep $((LIMIT * 33 / 100)) $MJX sweep --preset paper --run runs/gpu/learn \
    --seeds 1 --iterations 3 --out runs/gpu/sweep
  stage reliability $((LIMIT * 13 / 100)) python3 -m benchmarks.standup_reliability \
    --robots 1024 --threads 16 --out runs/gpu/reliability.json
  ;;
*)
  log "unknown stage list: $1 (learn, sweep, bench, short, standup, levers, profile, stream, stream1, paper, hybrid, timestep, verify or matvec)"
  exit 2
  ;;
esac
