#!/usr/bin/env bash
# adfq-train across a Slurm allocation: a Ray head on the first node (the run folder, replay,
# learner, evaluator and the Zenoh router), Ray workers with actor slots on the others, and
# `adfq-train launch --backend ray` on the head. Ray only places the processes; every
# transition and weight goes over Zenoh, with mutual TLS and passwords (`--secrets`).
#
# A template: fill in each @...@ below, then submit, e.g.
#   sed -e 's|@NODES@|4|' -e 's|@ACTORS_PER_NODE@|8|' ... deploy/slurm/adfq-ray.sbatch > run.sbatch
#   sbatch run.sbatch
#   @JOB_NAME@        Slurm job name
#   @NODES@           nodes (1 head + workers)
#   @CPUS_PER_NODE@   CPUs Slurm gives each node's task
#   @TIME@            wall-clock limit, HH:MM:SS
#   @REPO@            the adfq-train checkout with its .venv, on a shared filesystem
#   @RUN_DIR@         the run folder, on a shared filesystem (the secrets live beside it)
#   @PRESET@          the config preset (attn, cartpole, ...)
#   @STEPS@           the run's budget in transitions
#   @ACTORS_PER_NODE@ actor processes per worker node
#   @HEAD_GPUS@       GPUs of the head for the learner: 0, or 1 with --set learner.device=cuda
#
# Ray's control plane is not a trust boundary: keep the allocation's network private.
#SBATCH --job-name=@JOB_NAME@
#SBATCH --nodes=@NODES@
#SBATCH --ntasks-per-node=1
#SBATCH --cpus-per-task=@CPUS_PER_NODE@
#SBATCH --time=@TIME@
#SBATCH --output=@RUN_DIR@-slurm-%j.log
set -euo pipefail

cd "@REPO@"
source .venv/bin/activate
export RAY_USAGE_STATS_ENABLED=0

mapfile -t nodes < <(scontrol show hostnames "$SLURM_JOB_NODELIST")
head_node=${nodes[0]}
head_ip=$(srun --overlap --nodes=1 --ntasks=1 -w "$head_node" hostname --ip-address | awk '{print $1}')
ray_port=6379
workers=$((${#nodes[@]} - 1))
actors=$((workers * @ACTORS_PER_NODE@))

srun --overlap --nodes=1 --ntasks=1 -w "$head_node" \
    ray start --head --block --node-ip-address="$head_ip" --port="$ray_port" \
    --num-cpus=@CPUS_PER_NODE@ --num-gpus=@HEAD_GPUS@ --resources='{"adfq_storage": 1}' \
    --include-dashboard=false &
sleep 15
for node in "${nodes[@]:1}"; do
    srun --overlap --nodes=1 --ntasks=1 -w "$node" \
        ray start --block --address="$head_ip:$ray_port" --num-cpus=@CPUS_PER_NODE@ \
        --resources='{"adfq_actor": @ACTORS_PER_NODE@}' &
done

# Every node must have joined before the launch counts the actor slots.
until python -c "import ray, sys; ray.init(address='$head_ip:$ray_port', log_to_driver=False); \
sys.exit(0 if len([n for n in ray.nodes() if n['Alive']]) == ${#nodes[@]} else 1)" 2>/dev/null; do
    sleep 5
done

# The router is reached at the head's address, so its certificate names it.
secrets="@RUN_DIR@-secrets"
if [ ! -f "$secrets/ca.pem" ]; then
    adfq-train certs make --out "$secrets" --actors "$actors" --router-host "$head_ip"
fi

status=0
adfq-train launch --backend ray --address "$head_ip:$ray_port" --actors "$actors" \
    --preset "@PRESET@" --steps "@STEPS@" --run-dir "@RUN_DIR@" --secrets "$secrets" || status=$?
ray stop
exit "$status"
