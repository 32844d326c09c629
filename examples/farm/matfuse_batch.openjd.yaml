# Open Job Description (2023-09) job for `matfuse-usd batch` on a farm: AWS Deadline Cloud runs it as
# it is, and `openjd run` runs it on one machine. One task per shard, then one task that merges the
# shards' reports and fails the job when any scene failed.
#
#   openjd run examples/farm/matfuse_batch.openjd.yaml -p Inputs=/show/assets -p OutDir=/show/materials \
#       -p ShardCount=16
specificationVersion: jobtemplate-2023-09
name: matfuse-usd batch
parameterDefinitions:
  - name: Inputs
    type: PATH
    objectType: DIRECTORY
    dataFlow: IN
    description: The library of USD scenes (searched recursively).
  - name: OutDir
    type: PATH
    objectType: DIRECTORY
    dataFlow: OUT
    description: The output root shared by every shard; the merged report is OutDir/report.json.
  - name: ShardCount
    type: INT
    minValue: 1
    maxValue: 10000
    default: 4
    description: How many tasks share the scenes.
  - name: Model
    type: STRING
    default: default
    description: "'default' or a model folder on the workers."
  - name: DeliveryArgs
    type: STRING
    default: ""
    description: Further batch flags, e.g. "--gltf --mtlx --texture-format exr --steps 20".
  - name: MatfuseUsd
    type: STRING
    default: matfuse-usd
    description: The matfuse-usd executable on the workers.
steps:
  - name: Shards
    parameterSpace:
      taskParameterDefinitions:
        - name: Shard
          type: INT
          range: "1-{{Param.ShardCount}}"
    script:
      actions:
        onRun:
          command: /bin/sh
          args: ["{{Task.File.Run}}"]
      embeddedFiles:
        - name: Run
          type: TEXT
          data: |
            set -e
            # Task Shard (1..N) runs batch shard Shard-1 of N; its report goes beside the others.
            exec "{{Param.MatfuseUsd}}" batch "{{Param.Inputs}}" --out "{{Param.OutDir}}" \
                --model "{{Param.Model}}" --shard "$(( {{Task.Param.Shard}} - 1 ))/{{Param.ShardCount}}" \
                --report "{{Param.OutDir}}/.reports/shard-{{Task.Param.Shard}}.json" {{Param.DeliveryArgs}}
  - name: MergeReports
    dependencies:
      - dependsOn: Shards
    script:
      actions:
        onRun:
          command: /bin/sh
          args: ["{{Task.File.Merge}}"]
      embeddedFiles:
        - name: Merge
          type: TEXT
          data: |
            set -e
            set --
            for i in $(seq 1 {{Param.ShardCount}}); do set -- "$@" "{{Param.OutDir}}/.reports/shard-$i.json"; done
            exec "{{Param.MatfuseUsd}}" batch-report merge "$@" --out "{{Param.OutDir}}/report.json"
