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
  # Every value reaches the command as an argument of its own ("$1", "$2", ...): a path is never
  # pasted into shell text, so quotes, $(...), backticks, $HOME or newlines in it stay the path.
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
          args: ["{{Task.File.Run}}", "{{Param.MatfuseUsd}}", "{{Param.Inputs}}", "{{Param.OutDir}}",
                 "{{Param.Model}}", "{{Task.Param.Shard}}", "{{Param.ShardCount}}", "{{Param.DeliveryArgs}}"]
      embeddedFiles:
        - name: Run
          type: TEXT
          data: |
            set -ef  # -f: the flags in DeliveryArgs are split into words, never expanded as file patterns
            # Task Shard (1..N) runs batch shard Shard-1 of N; its report goes beside the others.
            # $7 (DeliveryArgs) unquoted on purpose: split into its flags.
            exec "$1" batch "$2" --out "$3" --model "$4" --shard "$(( $5 - 1 ))/$6" \
                --report "$3/.reports/shard-$5.json" $7
  - name: MergeReports
    dependencies:
      - dependsOn: Shards
    script:
      actions:
        onRun:
          command: /bin/sh
          args: ["{{Task.File.Merge}}", "{{Param.MatfuseUsd}}", "{{Param.OutDir}}", "{{Param.ShardCount}}"]
      embeddedFiles:
        - name: Merge
          type: TEXT
          data: |
            set -ef
            matfuse_usd=$1 out=$2 count=$3
            set --
            i=1
            while [ "$i" -le "$count" ]; do set -- "$@" "$out/.reports/shard-$i.json"; i=$((i + 1)); done
            exec "$matfuse_usd" batch-report merge "$@" --out "$out/report.json"
