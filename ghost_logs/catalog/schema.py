"""The catalog's tables: one DDL string per table, in the order they are created.

The catalog is derived from the episode files and can always be rebuilt, so a catalog whose
``schema_version`` differs from :data:`SCHEMA_VERSION` is rebuilt from scratch rather than migrated.
Child tables are keyed by ``episode_id``; ``episodes`` is keyed by ``path`` because a file that
does not decode (status ``invalid``) has no episode id but still has a row.
Child tables carry no primary key: their rows are only ever replaced per episode, and an ART
index on 10^7 step rows would slow every insert. Units are in the column names;
``docs/catalog.md`` documents every column.
"""

from __future__ import annotations

SCHEMA_VERSION = 8  # 2: cameras.parent_frame / T_parent_optical; 3: steps in generation files; 4: unclosed recordings are incomplete rows; 5: goal_predictions.chosen_component_error_m; 6: findings, episode_quality; 7: episodes' recovery-data columns (has_expert_action, dart_noise_m, recovery, has_intervention, ...); 8: rollouts' derived sub-goals (gripper from the trajectory, true from goal predictions)

# `ghost doctor`'s findings (no image checks) and the quality score, filled by `ghost index`.
DOCTOR_TABLES = ("findings", "episode_quality")

# Tables filled from episode files (rows of one file are replaced together). `steps` is one of
# them for readers, but it is stored apart: see STEPS_DDL.
EPISODE_TABLES = ("cameras", "subgoals", "steps", "outcomes", "goal_predictions", *DOCTOR_TABLES)
MAIN_EPISODE_TABLES = ("cameras", "subgoals", "outcomes", "goal_predictions", "steps_location", *DOCTOR_TABLES)
# Every table a user predicate may name (in a sub-query).
QUERYABLE_TABLES = ("episodes", *EPISODE_TABLES, "runs", "splits")

DDL: dict[str, str] = {
    "catalog_meta": """
        CREATE TABLE catalog_meta (
            key VARCHAR PRIMARY KEY,
            value VARCHAR NOT NULL
        )""",
    "episodes": """
        CREATE TABLE episodes (
            path VARCHAR PRIMARY KEY,          -- relative to the workspace when inside it, else absolute
            episode_id VARCHAR,                -- NULL when the file could not be decoded
            status VARCHAR NOT NULL,           -- ok | incomplete | invalid
            reason VARCHAR NOT NULL,           -- why incomplete/invalid ('' when ok)
            size_bytes BIGINT NOT NULL,
            mtime_ns BIGINT NOT NULL,
            sha256 VARCHAR NOT NULL,           -- of the whole .mcap file
            annotations_path VARCHAR,          -- sidecar of human sub-goal annotations, if any
            annotations_sha256 VARCHAR,        -- of the sidecar; NULL without one
            duplicate_of VARCHAR,              -- path already indexed with the same episode_id
            indexed_at TIMESTAMPTZ NOT NULL,
            kind VARCHAR,                      -- teleop | human | rollout
            embodiment VARCHAR,
            task VARCHAR,
            instruction VARCHAR,
            objects VARCHAR[],
            variant VARCHAR,
            source VARCHAR,                    -- sim | real
            fps DOUBLE,
            seed BIGINT,
            operator VARCHAR,
            policy VARCHAR,
            checkpoint VARCHAR,
            extra_json VARCHAR,                -- the record's free-form extra.* fields, a JSON object
            success BOOLEAN,
            steps_completed INTEGER,
            steps_total INTEGER,
            score DOUBLE,
            failure_reason VARCHAR,
            record_status VARCHAR,             -- complete | incomplete, as written in the file
            num_steps INTEGER,
            start_time_ns BIGINT,
            end_time_ns BIGINT,
            duration_s DOUBLE,
            cameras VARCHAR[],
            num_subgoals INTEGER,
            num_outcomes INTEGER,
            num_goal_predictions INTEGER,
            has_expert_action BOOLEAN,         -- carries /action/expert (the label differs from the executed action)
            dart_noise_m DOUBLE,               -- extra.dart_noise_m: the noise injected into the executed actions
            recovery VARCHAR,                  -- extra.recovery: the kind of recovery data ('' / NULL: none)
            miss_prob DOUBLE,                  -- extra.miss_prob: the recorder's chance of a deliberate miss
            relabelled_from VARCHAR,           -- extra.relabelled_from: the rollout `ghost relabel` labelled
            has_intervention BOOLEAN,          -- any /intervention step is True (a human took over)
            num_intervention_steps INTEGER,
            recorded_at VARCHAR,
            format_version VARCHAR,
            software_version VARCHAR
        )""",
    "cameras": """
        CREATE TABLE cameras (
            episode_id VARCHAR NOT NULL,
            camera VARCHAR NOT NULL,
            width_px INTEGER NOT NULL,
            height_px INTEGER NOT NULL,
            K DOUBLE[3][3] NOT NULL,           -- pixels, row-major
            D DOUBLE[] NOT NULL,               -- plumb_bob distortion
            parent_frame VARCHAR NOT NULL,     -- world (fixed camera) | ee (mounted on the gripper)
            T_parent_optical DOUBLE[4][4] NOT NULL,  -- metres; maps <camera>_optical points into parent_frame
            T_world_optical DOUBLE[4][4],      -- = T_parent_optical for fixed cameras; NULL for mounted ones
            has_depth BOOLEAN NOT NULL
        )""",
    "subgoals": """
        CREATE TABLE subgoals (
            episode_id VARCHAR NOT NULL,
            source VARCHAR NOT NULL,           -- gripper | annotation | true (a rollout's scored targets)
            origin VARCHAR NOT NULL,           -- file | sidecar | trajectory | goal_predictions (where it came from)
            "index" INTEGER NOT NULL,          -- 0-based order within (episode, source)
            step INTEGER NOT NULL,
            log_time_ns BIGINT,
            time_s DOUBLE,                     -- since the episode's first step
            label VARCHAR NOT NULL,
            keypoints_m DOUBLE[3][4] NOT NULL  -- 4 keypoints x (x, y, z), world, metres
        )""",
    "outcomes": """
        CREATE TABLE outcomes (
            episode_id VARCHAR NOT NULL,
            subgoal_index INTEGER NOT NULL,
            label VARCHAR NOT NULL,
            step INTEGER NOT NULL,
            log_time_ns BIGINT,
            time_s DOUBLE,
            success BOOLEAN NOT NULL,
            failure_reason VARCHAR NOT NULL
        )""",
    "goal_predictions": """
        CREATE TABLE goal_predictions (
            episode_id VARCHAR NOT NULL,
            step INTEGER NOT NULL,
            subgoal_index INTEGER NOT NULL,
            policy VARCHAR NOT NULL,
            log_time_ns BIGINT,
            time_s DOUBLE,
            num_components INTEGER NOT NULL,
            weights DOUBLE[] NOT NULL,
            means_m DOUBLE[3][4][] NOT NULL,   -- K components x 4 keypoints x (x, y, z)
            sampled_m DOUBLE[3][4] NOT NULL,
            target_m DOUBLE[3][4],             -- the true sub-goal; NULL when unknown
            target_source VARCHAR,             -- message | subgoal | NULL
            error_m DOUBLE[4],                 -- ||sampled - target|| per keypoint, metres
            mean_error_m DOUBLE,
            best_component_error_m DOUBLE,     -- min over components of the mean keypoint error
            chosen_component_error_m DOUBLE,   -- the same error of the component nearest the sampled goal
            sigma_m DOUBLE,
            nll DOUBLE                         -- NaN when the writer did not know it
        )""",
    # Where each episode's step rows live: steps are ~90% of the catalog's bytes, so they are kept
    # in immutable generation files (catalog.steps/steps-<generation>-<id>.duckdb), one written per
    # index run; the main file, copied on every run, stays small. See ghost_logs/catalog/steps.py.
    "step_generations": """
        CREATE TABLE step_generations (
            generation INTEGER PRIMARY KEY,
            file VARCHAR NOT NULL,             -- name inside <workspace>/catalog.steps/
            num_rows BIGINT NOT NULL,          -- rows written (live or superseded)
            created_at TIMESTAMPTZ NOT NULL
        )""",
    "steps_location": """
        CREATE TABLE steps_location (
            episode_id VARCHAR NOT NULL,
            generation INTEGER NOT NULL,
            num_rows BIGINT NOT NULL
        )""",
    "runs": """
        CREATE TABLE runs (
            run_id VARCHAR PRIMARY KEY,
            name VARCHAR,
            method VARCHAR,
            split VARCHAR,
            created_at TIMESTAMPTZ,
            status VARCHAR,
            config_json VARCHAR,
            checkpoint_path VARCHAR
        )""",
    "splits": """
        CREATE TABLE splits (
            name VARCHAR PRIMARY KEY,
            path VARCHAR NOT NULL,
            size_bytes BIGINT NOT NULL,
            mtime_ns BIGINT NOT NULL,
            created_at VARCHAR,
            predicate VARCHAR,
            params_json VARCHAR,
            seed BIGINT,
            val_frac DOUBLE,
            stratify VARCHAR,
            num_train INTEGER,
            num_val INTEGER
        )""",
    "findings": """
        CREATE TABLE findings (
            episode_id VARCHAR NOT NULL,
            rule VARCHAR NOT NULL,             -- stable rule ID, docs/doctor.md (e.g. TIME001)
            severity VARCHAR NOT NULL,         -- info | warn | error
            first_step INTEGER,                -- inclusive step range; NULL for the whole episode
            last_step INTEGER,
            value DOUBLE,                      -- what was measured, in the unit the message names
            expected VARCHAR NOT NULL,         -- the range it should lie in
            message VARCHAR NOT NULL,
            fix VARCHAR NOT NULL               -- what to do
        )""",
    "episode_quality": """
        CREATE TABLE episode_quality (
            episode_id VARCHAR NOT NULL,
            quality_score DOUBLE NOT NULL,     -- 0.5^(error rules) * 0.9^(warning rules); 1 = clean
            num_errors INTEGER NOT NULL,       -- findings by severity
            num_warnings INTEGER NOT NULL,
            num_info INTEGER NOT NULL
        )""",
}

# The table of a generation file; readers see the live rows of all generations as `steps`.
STEPS_DDL = """
        CREATE TABLE steps (
            episode_id VARCHAR NOT NULL,
            step INTEGER NOT NULL,
            log_time_ns BIGINT NOT NULL,
            time_s DOUBLE NOT NULL,            -- since the episode's first step
            gripper_opening_m DOUBLE,
            gripper_closed BOOLEAN,
            keypoints_m DOUBLE[3][4],          -- 4 keypoints x (x, y, z), world, metres; NULL if not logged
            keypoint_confidence FLOAT[4],
            action DOUBLE[10]                  -- position m (3), 6D rotation (6), gripper opening m (1)
        )"""

INDEXES = (
    "CREATE INDEX episodes_episode_id ON episodes (episode_id)",
)
