//! shm-schema
