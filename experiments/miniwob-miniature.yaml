# The closed loop in miniature on SmolLM2-135M-Instruct and three MiniWoB++ tasks, sized to finish in
# about 70 minutes on two CPU cores shared with other work (see docs/miniature-loop.md for the run and its reading).
#   WEBSYNTH_DATABASE_URL=postgresql+psycopg://postgres@127.0.0.1:5432/websynth_loop \
#     websynth pipeline experiments/miniwob-miniature.yaml --report docs/miniature-loop.md
# Rerun the same command after a kill: finished stages are skipped.
name: miniwob-miniature
base_model: smollm2
out_dir: websynth-out/pipeline
threads: 1              # bench/train_throughput.py: one thread is 3x faster than two on this shared machine
seed: 0
# single-step tasks a random explorer solves now and then (so there are real successes to learn
# from and to train the reward model on), whose pages are short enough for a 1,280-token budget
tasks: [click-test-2, click-button, focus-text]
collect:
  first_seed: 0
  seeds: 40              # 40 episodes per task; every 4th seed (10 per task) held out
  steps_per_episode: 4
  holdout_every: 4
train:
  max_length: 1280       # world-model rows are two pages plus the prompt: p50 ~940 tokens
  lora_r: 8
  learning_rate: 4.0e-4
  # a step is one record of ~1,100 tokens: ~11 s on a free core (bench/train_throughput.py: ~100
  # tokens/s), ~27 s at the ~40% of a core this shared machine gives one process
  world_model_steps: 30
  reward_steps: 20
  policy_steps: 15
  eval_fraction: 0.1
fidelity:
  transitions: 6         # a page generation is 30-60 s on SmolLM2 under this load
  max_tokens: 384
reward:
  episodes: 18           # 6 of the 10 held-out episodes per task
  max_tokens: 48
synthesis:
  first_seed: 100        # train seeds the collection did not use
  seeds_per_task: 1      # 3 jobs
  iterations: 2          # ~3 min an expansion under load (3 pages, 3 scores, one policy call)
  max_depth: 2
  parallel: 1
  k: 3
  wall_time_s: 600
  policy_max_tokens: 96   # the action constraint keeps 96 tokens for the summary phrase and the action
  world_model_max_tokens: 384
  reward_max_tokens: 48
eval:
  seeds_per_task: 20     # held-out seeds 10000-10019 (a first pass used 5; see the report)
  max_steps: 3
  max_tokens: 96         # all of it the constraint's room for the action: no free reasoning
  conditions: [base, synthetic, real, mixed]
# Not in the checked-in run (no endpoint here): an OpenAI-compatible teacher adds the TextUI stage
# and stage 1 of every policy adapter; a judge replaces the trained reward model. Keys come from
# the environment.
# teacher: {backend: openai, base_url: "http://127.0.0.1:8000/v1", model: Qwen2.5-7B-Instruct,
#           api_key: "${OPENAI_API_KEY}", max_tokens: 512, temperature: 0.0}
# judge: {backend: openai, base_url: "http://127.0.0.1:8000/v1", model: Qwen2.5-7B-Instruct,
#         api_key: "${OPENAI_API_KEY}", max_tokens: 256, temperature: 0.0}
