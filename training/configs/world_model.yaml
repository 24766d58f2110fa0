# The world model (section 3.2) on Qwen2.5-7B-Instruct, from real transitions:
#   websynth dataset world-model --from-db -o data/world_model --max-tokens 16384 --tokenizer /models/Qwen2.5-7B-Instruct
#   websynth train world_model.yaml
# Serve: vllm serve /models/Qwen2.5-7B-Instruct --enable-lora --max-lora-rank 64 \
#          --lora-modules world_model=runs/world_model/stage-1-world_model/adapter
base_model: /models/Qwen2.5-7B-Instruct
output_dir: runs/world_model
seed: 0
max_length: 16384            # a record is two whole pages: rows longer than this were dropped, never cut
lora: {r: 64, alpha: 128, dropout: 0.05}
optim:
  learning_rate: 1.0e-4
  batch_size: 1
  gradient_accumulation_steps: 16
  epochs: 2
  warmup_steps: 20
  gradient_checkpointing: true
save_steps: 100
eval_steps: 100
stages:
  - name: world_model
    eval_fraction: 0.05
    datasets:
      - {path: data/world_model/world_model.jsonl}
